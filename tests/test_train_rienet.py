"""Unsupervised training loop: the loss goes down, checkpoints resume exactly; MAE/MIE metrics."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from registration.checkpoint import load_checkpoint
from odom.rienet_data import AugmentConfig, PairDataset, SourceSpec
from registration.metrics import pair_errors, registration_metrics
from registration.synthetic import structured_cloud
from odom.rienet_train import TrainConfig, Trainer, ValidationConfig

SMALL = dict(k=8, conv_channels=[8, 8, 16, 16], emb_dims=32, k2=4, num_points=96, top_k_inliers=48, huber_beta=0.0225, n_iters=2)


def _write_scans(folder: Path, n: int = 8, step_m: float = 0.4) -> None:
    """A folder of .bin scans of one street scene seen from a sensor moving along x."""
    folder.mkdir(parents=True)
    scene = structured_cloud(6000, np.random.default_rng(0), extent=12.0)
    for i in range(n):
        rng = np.random.default_rng(100 + i)
        pts = scene[rng.choice(len(scene), 4000, replace=False)] - np.array([step_m * i, 0.0, 0.0])
        pts = pts + rng.normal(0, 0.01, pts.shape)
        np.c_[pts, np.zeros(len(pts))].astype(np.float32).tofile(folder / f"{i:06d}.bin")


def _config(tmp_path: Path, **kw) -> TrainConfig:
    folder = tmp_path / "scans"
    if not folder.exists():
        _write_scans(folder)
    base = dict(
        model="fast",
        overrides=SMALL,
        sources=[SourceSpec(spec=str(folder))],
        validation=ValidationConfig(sources=[SourceSpec(spec=str(folder))], gaps=[2], pairs_per_gap=2, every_steps=1000),
        max_gap=3,
        augment=AugmentConfig(yaw_deg=5.0, tilt_deg=1.0),
        lr=1e-2,
        schedule="constant",
        max_steps=30,
        checkpoint_every=10,
        out_dir=str(tmp_path / "run"),
        device="cpu",
        num_threads=1,  # tiny tensors: more threads only spin on this shared CPU
        seed=0,
    )
    base.update(kw)
    return TrainConfig(**base)


def test_short_training_lowers_the_loss_and_resumes(tmp_path: Path) -> None:
    # lr 3e-3 and 9 validation pairs: over seeds 0-5 the loss fell to 0.64-0.77x of its start
    # (at lr 1e-2 and 2 pairs it ranged 0.65-0.92x: too noisy to assert on).
    cfg = _config(tmp_path, lr=3e-3)
    cfg = cfg.model_copy(update={"validation": cfg.validation.model_copy(update={"gaps": [1, 2, 3], "pairs_per_gap": 3})})
    trainer = Trainer(cfg)
    before = trainer.validate()
    summary = trainer.fit(progress=False)
    after = trainer.validate()
    assert summary.steps == 30 and trainer.step == 30
    assert after.loss < 0.9 * before.loss, (before.loss, after.loss)

    last = tmp_path / "run" / "last.pt"
    data = load_checkpoint(last, trainer.rienet)
    assert data["extra"]["step"] == 30
    assert (tmp_path / "run" / "best.pt").is_file()

    # resume into a fresh trainer with a longer budget: same step, same optimiser state
    resumed = Trainer(cfg.model_copy(update={"max_steps": 35}))
    resumed.resume(last)
    assert resumed.step == 30
    assert resumed.scheduler.last_epoch == trainer.scheduler.last_epoch == 30
    s_old, s_new = trainer.optimizer.state_dict(), resumed.optimizer.state_dict()
    assert s_old["state"].keys() == s_new["state"].keys() and len(s_new["state"]) > 0
    for key, st in s_old["state"].items():
        assert torch.equal(st["exp_avg"], s_new["state"][key]["exp_avg"])
        assert torch.equal(st["exp_avg_sq"], s_new["state"][key]["exp_avg_sq"])
        assert float(st["step"]) == float(s_new["state"][key]["step"]) == 30.0
    for a, b in zip(trainer.model.parameters(), resumed.model.parameters()):
        assert torch.equal(a, b)

    # the resumed run continues from step 30 (not from 0) and keeps learning
    frozen = [p.detach().clone() for p in resumed.model.parameters()]
    summary2 = resumed.fit(progress=False)
    assert summary2.steps == 35
    assert load_checkpoint(last, resumed.rienet)["extra"]["step"] == 35
    assert any(not torch.equal(a, b) for a, b in zip(frozen, resumed.model.parameters()))


def test_samples_are_seeded_per_epoch_and_index(tmp_path: Path) -> None:
    cfg = _config(tmp_path)
    trainer = Trainer(cfg)
    data: PairDataset = trainer.train_data
    a, b, c = data.sample(0, 0), data.sample(0, 0), data.sample(0, 1)
    assert np.array_equal(a.source, b.source)  # reproducible
    assert a.name != c.name or not np.array_equal(a.source, c.source)  # a new draw per sample
    d = data.sample(1, 0)  # another epoch: another draw of the same index
    assert d.name != a.name or not np.array_equal(a.source, d.source)
    assert a.source.shape == (SMALL["num_points"], 3) and a.source_knn.shape == (SMALL["num_points"], 8)


def _T(euler_zyx_deg=(0.0, 0.0, 0.0), t=(0.0, 0.0, 0.0)) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("zyx", euler_zyx_deg, degrees=True).as_matrix()
    T[:3, 3] = t
    return T


def test_registration_metrics_on_known_cases() -> None:
    m = registration_metrics(_T((3.0, 0, 0), (0.3, 0.4, 0.0)), np.eye(4))
    assert m.mie_r_deg == pytest.approx(3.0, abs=1e-9)
    assert m.mae_r_deg == pytest.approx(1.0, abs=1e-9)  # (3 + 0 + 0) / 3
    assert m.mie_t_m == pytest.approx(0.5, abs=1e-12)
    assert m.mae_t_m == pytest.approx(0.7 / 3, abs=1e-12)
    assert m.pairs == 1

    # Euler differences wrap: yaw 179 vs -179 is 2 degrees
    e = pair_errors(_T((-179.0, 0, 0)), _T((179.0, 0, 0)))
    assert e.mae_r_deg[0] == pytest.approx(2.0 / 3, abs=1e-9)
    assert e.mie_r_deg[0] == pytest.approx(2.0, abs=1e-9)

    # a rotation about x by 4 deg on top of a ground truth yaw: MIE is the relative angle
    gt = _T((30.0, 0, 0), (1.0, 2.0, 3.0))
    est = gt @ _T((0, 0, 4.0), (0.0, 0.0, 0.0))
    e = pair_errors(est, gt)
    assert e.mie_r_deg[0] == pytest.approx(4.0, abs=1e-9)
    assert e.mie_t_m[0] == pytest.approx(0.0, abs=1e-12)

    # means over pairs
    m = registration_metrics(np.stack([np.eye(4), _T(t=(0.0, 0.0, 1.0))]), np.stack([np.eye(4), np.eye(4)]))
    assert m.mie_t_m == pytest.approx(0.5) and m.mae_t_m == pytest.approx(1.0 / 6) and m.mie_r_deg == pytest.approx(0.0, abs=1e-6)


def test_init_weights_fine_tunes_from_a_checkpoint_with_other_voxels(tmp_path: Path) -> None:
    from registration.errors import CheckpointError

    trainer = Trainer(_config(tmp_path, max_steps=5))
    trainer.fit(progress=False)
    weights = tmp_path / "run" / "best.pt"
    tuned = Trainer(_config(tmp_path, out_dir=str(tmp_path / "ft"), overrides={**SMALL, "voxel_method": "first"}))
    tuned.init_weights(weights)
    assert tuned.step == 0 and len(tuned.optimizer.state_dict()["state"]) == 0  # fresh optimiser
    saved = torch.load(weights, map_location="cpu", weights_only=True)["state_dict"]  # best, maybe step 0
    tuned_state = tuned.model.state_dict()
    assert saved.keys() == tuned_state.keys()
    for name, value in saved.items():
        assert torch.equal(value, tuned_state[name]), name
    assert tuned.train_data.caches[0].voxel_method == "first"
    wider = Trainer(_config(tmp_path, out_dir=str(tmp_path / "w"), overrides={**SMALL, "emb_dims": 48}))
    with pytest.raises(CheckpointError, match="emb_dims"):
        wider.init_weights(weights)

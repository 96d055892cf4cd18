"""Registrar API, covariance, checkpoints and config loading."""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest
import torch
from scipy.spatial.transform import Rotation

from registration.errors import CheckpointError, ConfigError, RegistrationError
from registration import RIENetConfig, Registrar, get_registrar, load_rienet_config
from registration.api import PreparedCloud
from registration.checkpoint import load_checkpoint, save_checkpoint, stored_config
from registration.covariance import estimate_normals, point_jacobians, registration_covariance, smallest_eigenpairs
from registration.preprocess import clean_points, knn_numpy
from registration.model import get_model
from registration.synthetic import random_transform, synthetic_pair

SMALL = dict(
    preset="test", k=8, conv_channels=[8, 8, 16, 16], emb_dims=32, k2=4, num_points=256,
    voxel_size=0.2, n_iters=2, n_iters_with_init=2, device="cpu",
)


@pytest.fixture(scope="module")
def registrar() -> Registrar:
    return Registrar(RIENetConfig(**SMALL), weights=None)


@pytest.fixture(scope="module")
def pair():
    return synthetic_pair(3000, np.random.default_rng(0))


def test_result_shapes_dtypes_and_cpu(registrar: Registrar, pair) -> None:
    src, tgt, _ = pair
    res = registrar.register(src, tgt)
    n = SMALL["num_points"]
    assert res.transform.shape == (4, 4) and res.transform.dtype == np.float64
    assert abs(np.linalg.det(res.transform[:3, :3]) - 1.0) < 1e-6
    np.testing.assert_array_equal(res.transform[3], [0, 0, 0, 1])
    assert res.source_points.shape == (n, 3) and res.pseudo_targets.shape == (n, 3)
    assert res.inlier_weights.shape == (n,) and ((res.inlier_weights > 0) & (res.inlier_weights <= 1)).all()
    assert res.covariance.shape == (6, 6)
    np.testing.assert_allclose(res.covariance, res.covariance.T)
    assert np.linalg.eigvalsh(res.covariance).min() > 0
    assert 0 < res.fitness.mean_weight <= 1 and 0 <= res.fitness.inlier_ratio <= 1
    assert res.timing.total_ms >= res.timing.network_ms > 0
    assert registrar.device.type == "cpu" and next(registrar.model.parameters()).device.type == "cpu"
    # the sampled points stay mappable to the down-sampled cloud
    prepared = registrar.prepare(src)
    np.testing.assert_array_equal(prepared.points, prepared.voxel_points[prepared.indices])
    assert prepared.features is not None and prepared.features.shape == (1, n, SMALL["emb_dims"])


def test_target_features_are_cached(registrar: Registrar, pair) -> None:
    src, tgt, _ = pair
    target = registrar.prepare(tgt)
    feats = target.features
    a = registrar.register(src, target)
    b = registrar.register(src, target)
    assert target.features is feats and a.timing.features_ms == 0.0
    np.testing.assert_array_equal(a.transform, b.transform)
    c = registrar.register(src, tgt)  # raw arrays: the same sampling, so the same answer
    np.testing.assert_allclose(c.transform, a.transform, atol=1e-5)


def test_init_is_applied_before_the_network_and_composed(registrar: Registrar, pair) -> None:
    src, tgt, _ = pair
    source, target = registrar.prepare(src, features=False), registrar.prepare(tgt)
    T0 = random_transform(np.random.default_rng(5), 20.0, 2.0)
    with_init = registrar.register(source, target, init=T0)
    moved = dataclasses.replace(source, points=source.points @ T0[:3, :3].T + T0[:3, 3])
    plain = registrar.register(moved, target)
    np.testing.assert_allclose(with_init.transform, plain.transform @ T0, atol=1e-4)
    np.testing.assert_allclose(with_init.inlier_weights, plain.inlier_weights, atol=1e-5)
    np.testing.assert_allclose(with_init.source_points, source.points)  # source frame, not moved
    assert np.abs(with_init.transform - registrar.register(source, target).transform).max() > 1e-3


def test_bad_inputs_raise(registrar: Registrar) -> None:
    with pytest.raises(RegistrationError):
        registrar.prepare(np.zeros((5, 3)))
    with pytest.raises(RegistrationError):
        registrar.prepare(np.zeros((100,)))
    pts = np.random.default_rng(0).normal(size=(500, 3)) * 5
    with pytest.raises(RegistrationError):
        registrar.register(pts, pts, init=np.eye(3))


def test_covariance_jacobian_matches_gtsam_right_perturbation() -> None:
    gtsam = pytest.importorskip("gtsam")
    rng = np.random.default_rng(1)
    T = random_transform(rng, 40.0, 3.0)
    p = rng.normal(size=(4, 3)) * 5
    J = point_jacobians(T, p)
    pose, eps = gtsam.Pose3(T), 1e-6
    for a in range(6):
        xi = np.zeros(6)
        xi[a] = eps
        plus = pose.compose(gtsam.Pose3.Expmap(xi)).matrix()
        minus = pose.compose(gtsam.Pose3.Expmap(-xi)).matrix()
        num = ((p @ plus[:3, :3].T + plus[:3, 3]) - (p @ minus[:3, :3].T + minus[:3, 3])) / (2 * eps)
        np.testing.assert_allclose(J[:, :, a], num, atol=1e-6)


def _cov_eigs(points: np.ndarray, rng: np.random.Generator, plane: bool = True) -> tuple[np.ndarray, np.ndarray]:
    T = random_transform(rng, 10.0, 1.0)
    q = points @ T[:3, :3].T + T[:3, 3] + rng.normal(0, 0.02, points.shape)
    normals = estimate_normals(points, knn_numpy(points, 16)) if plane else None
    cov = registration_covariance(T, points, q, np.ones(len(points)), normals=normals)
    return np.linalg.eigh(cov)


def test_corridor_covariance_has_one_large_direction() -> None:
    rng = np.random.default_rng(2)
    n = 4000
    x = rng.uniform(-15, 15, n)
    wall = rng.integers(0, 3, n)  # two walls y = +-2 and a floor z = 0, all along x
    corridor = np.c_[x, np.where(wall == 2, rng.uniform(-2, 2, n), np.where(wall == 0, -2.0, 2.0)),
                     np.where(wall == 2, 0.0, rng.uniform(0, 3, n))]
    vals, vecs = _cov_eigs(corridor, rng)
    # one poorly constrained direction (corner neighbourhoods of the sparse sampling leak a little) ...
    assert vals[-1] > 50 * vals[-2]
    assert abs(vecs[3, -1]) > 0.99  # ... the translation along the corridor (x; T rotates it <= 10 deg)
    # point-to-point information cannot see it: fixed correspondences pin every translation
    vals_pp, _ = _cov_eigs(corridor, rng, plane=False)
    assert vals_pp[-1] < 10 * vals_pp[-2]
    # a box room (six walls) is well constrained in point-to-plane too
    u = rng.uniform(-10, 10, (n, 3))
    face = rng.integers(0, 3, n)
    u[np.arange(n), face] = np.sign(u[np.arange(n), face]) * 10.0
    vals_box, _ = _cov_eigs(u, rng)
    assert vals_box[-1] < 10 * vals_box[-2]
    assert vals_box.max() < 1e-3


def test_covariance_floor_keeps_a_perfect_fit_finite() -> None:
    rng = np.random.default_rng(3)
    p = rng.uniform(-10, 10, (500, 3))
    cov = registration_covariance(np.eye(4), p, p, np.ones(500), sigma_floor=0.01)
    assert np.isfinite(cov).all() and np.linalg.eigvalsh(cov).min() > 0


def test_checkpoint_roundtrip_and_errors(tmp_path, pair) -> None:
    cfg = RIENetConfig(**SMALL)
    torch.manual_seed(7)
    model = get_model(cfg)
    path = tmp_path / "w.pt"
    save_checkpoint(path, model, cfg, extra={"epoch": 3})
    assert load_checkpoint(path, cfg)["extra"] == {"epoch": 3}
    src, tgt, _ = pair
    a = Registrar(cfg, weights=path).register(src, tgt)
    b = Registrar(cfg, weights=None).register(src, tgt)  # seed 0, not the saved weights
    with torch.random.fork_rng():
        torch.manual_seed(7)
        assert torch.equal(get_model(cfg).state_dict()["features.embed.linear.weight"], model.state_dict()["features.embed.linear.weight"])
    assert np.abs(a.transform - b.transform).max() > 0

    missing = tmp_path / "nope.pt"
    with pytest.raises(CheckpointError, match="nope.pt"):
        Registrar(cfg, weights=missing)
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"not a torch file at all")
    with pytest.raises(CheckpointError, match="corrupt.pt"):
        Registrar(cfg, weights=corrupt)
    nokeys = tmp_path / "nokeys.pt"
    torch.save({"weights": 1}, nokeys)
    with pytest.raises(CheckpointError, match="nokeys.pt.*state_dict"):
        load_checkpoint(nokeys, cfg)
    other = RIENetConfig(**{**SMALL, "emb_dims": 16, "kernel_size": 1})
    with pytest.raises(CheckpointError, match=r"w\.pt.*emb_dims.*kernel_size"):
        Registrar(other, weights=path)
    with pytest.raises(CheckpointError, match="test.pt"):  # no shipped weights for this preset
        get_registrar(cfg)


def test_stored_config_builds_the_saved_model(tmp_path) -> None:
    cfg = RIENetConfig(**SMALL)
    path = tmp_path / "w.pt"
    save_checkpoint(path, get_model(cfg), cfg)
    fields = stored_config(path)
    assert (fields["emb_dims"], fields["conv_channels"], fields["num_points"]) == (32, [8, 8, 16, 16], 256)
    assert RIENetConfig(**fields).model_fields_dict() == cfg.model_fields_dict()
    bare = tmp_path / "bare.pt"
    torch.save({"state_dict": {}}, bare)
    with pytest.raises(CheckpointError, match="bare.pt: no stored RIENet config"):
        stored_config(bare)
    with pytest.raises(CheckpointError, match="missing.pt: checkpoint not found"):
        stored_config(tmp_path / "missing.pt")


def test_config_presets_and_errors(tmp_path) -> None:
    assert load_rienet_config("paper") == RIENetConfig()
    fast = load_rienet_config("fast")
    assert fast.preset == "fast" and fast.emb_dims < 512 and fast.n_iters_with_init <= 2
    wide = load_rienet_config("wide")  # the fast method on a wider net, its consensus from no guess
    assert (wide.conv_channels, wide.emb_dims, wide.global_estimator) == ([32, 32, 64, 128], 192, "ransac")
    assert sum(p.numel() for p in get_registrar(wide).model.parameters()) == 64049  # its shipped weights load
    with pytest.raises(ConfigError, match="unknown RIENet preset"):
        load_rienet_config("nonexistent")
    bad = tmp_path / "bad.yaml"
    bad.write_text("k: [1, 2\n")
    with pytest.raises(ConfigError, match="bad.yaml"):
        load_rienet_config(str(bad))
    wrong = tmp_path / "wrong.yaml"
    wrong.write_text("k: 32\nno_such_field: 1\n")
    with pytest.raises(ConfigError, match="wrong.yaml"):
        load_rienet_config(wrong)


@pytest.mark.parametrize("ablation", [dict(refine_matching=False), dict(inlier_module="mlp"), dict(kernel_size=1), dict(reextract_features=False),
                                      dict(edge_conv="propagated")])
def test_ablations_run(ablation, pair) -> None:
    src, tgt, _ = pair
    res = Registrar(RIENetConfig(**{**SMALL, **ablation}), weights=None).register(src, tgt)
    assert res.transform.shape == (4, 4) and np.isfinite(res.transform).all()


def test_prepare_drops_non_finite_points(registrar: Registrar) -> None:
    pts = np.random.default_rng(4).uniform(-20, 20, (3000, 3))
    pts[::7] = np.nan
    pts[3::7, 1] = np.inf
    pts[5::7, 2] = -np.inf
    cloud = registrar.prepare(pts, features=False)
    assert np.isfinite(cloud.points).all() and cloud.points.shape == (SMALL["num_points"], 3)
    np.testing.assert_array_equal(clean_points(pts), pts[np.isfinite(pts).all(axis=1)])


def test_prepare_real_kitti_scan(kitti_root) -> None:
    from odom.registration_bench import load_kitti_scan

    cfg = load_rienet_config("fast")
    reg = Registrar(cfg.model_copy(update={"device": "cpu"}), weights=None)
    scan = load_kitti_scan(kitti_root, "01", 0)
    cloud = reg.prepare(scan)
    assert len(scan) > 100_000 and cloud.points.shape == (2048, 3)
    assert cloud.features.shape == (1, 2048, cfg.emb_dims)
    # 0.3 m voxels thin the scan (~122k points) to a few tens of thousands of centroids
    assert 10_000 < len(cloud.voxel_points) < len(scan) / 2
    res = reg.register(load_kitti_scan(kitti_root, "01", 1), cloud, init=np.eye(4))
    assert res.transform.shape == (4, 4) and np.isfinite(res.covariance).all()


def _room(rng: np.random.Generator, n: int = 4000) -> np.ndarray:
    """Floor and four walls of a 20 x 12 x 4 m room, 1 cm noise."""
    u = rng.uniform(size=(n, 2))
    faces = [
        np.c_[u[:, 0] * 20 - 10, u[:, 1] * 12 - 6, np.zeros(n)],
        np.c_[np.full(n, 10.0), u[:, 0] * 12 - 6, u[:, 1] * 4],
        np.c_[np.full(n, -10.0), u[:, 0] * 12 - 6, u[:, 1] * 4],
        np.c_[u[:, 0] * 20 - 10, np.full(n, 6.0), u[:, 1] * 4],
        np.c_[u[:, 0] * 20 - 10, np.full(n, -6.0), u[:, 1] * 4],
    ]
    pts = np.concatenate(faces)
    return pts + rng.normal(0, 0.01, pts.shape)


def test_covariance_at_a_refined_transform_grows_with_misalignment(registrar: Registrar) -> None:
    rng = np.random.default_rng(0)
    source, target = registrar.prepare(_room(rng)), registrar.prepare(_room(rng))
    res = registrar.register(source, target)
    at_truth = registrar.covariance_at(res, np.eye(4), source, target)
    off = np.eye(4)
    off[:3, 3] = [0.3, 0.0, 0.0]
    at_offset = registrar.covariance_at(res, off, source, target)
    assert np.linalg.eigvalsh(at_truth).min() > 0
    # Point-to-plane residuals at the truth are the 1 cm noise: sigma_t of a few mm.
    assert np.sqrt(np.diag(at_truth)[3:]).max() < 0.02
    # A 30 cm error inflates the residuals and so the translation variances.
    assert np.trace(at_offset[3:, 3:]) > 10.0 * np.trace(at_truth[3:, 3:])


def test_voxel_methods_centroid_and_first_point() -> None:
    from registration.preprocess import voxel_downsample

    rng = np.random.default_rng(3)
    cells = np.r_[0, rng.choice(np.arange(1, 1000), 49, replace=False)]
    centres = np.c_[cells % 10, (cells // 10) % 10, cells // 100] * 1.0 + 0.5  # 50 distinct 1 m voxels
    pts = np.repeat(centres, 6, axis=0) + rng.uniform(-0.45, 0.45, (300, 3))
    # open3d's grid starts half a voxel below the minimum corner: put that corner at 0.5 so its
    # voxel boundaries are the integers, like kiss-icp's floor(x / v)
    pts = np.maximum(pts, 0.5)
    cent = voxel_downsample(pts, 1.0, "centroid")
    first = voxel_downsample(pts, 1.0, "first")
    assert cent.shape == first.shape == (50, 3)
    means = pts.reshape(50, 6, 3).mean(axis=1)
    np.testing.assert_allclose(np.sort(cent, axis=0), np.sort(means, axis=0), atol=1e-9)
    # kiss-icp keeps the first point of each voxel in scan order: a real input point, not a mean
    firsts = pts.reshape(50, 6, 3)[:, 0]
    np.testing.assert_allclose(np.sort(first, axis=0), np.sort(firsts, axis=0), atol=1e-6)
    with pytest.raises(RegistrationError, match="voxel method"):
        voxel_downsample(pts, 1.0, "median")


def test_centroid_voxelizer_equals_open3d_in_first_point_order() -> None:
    import open3d as o3d

    from registration.preprocess import first_appearance_ids, voxel_centroids

    rng = np.random.default_rng(11)
    pts = rng.uniform([-40, -40, -3], [40, 40, 3], (20000, 3))
    pts[::7] = pts[::7].round(1)  # many points exactly on 0.3 m cell borders of some axis
    dense = voxel_centroids(pts, 0.3)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    ref = np.asarray(pcd.voxel_down_sample(0.3).points)
    assert dense.shape == ref.shape
    np.testing.assert_array_equal(dense[np.lexsort(dense.T)], ref[np.lexsort(ref.T)])
    # The sort used for huge grids gives the same voxel ids, in the same order.
    rel = np.floor((pts - (pts.min(axis=0) - 0.15)) / 0.3).astype(np.int64)
    keys = (rel[:, 0] * (rel[:, 1].max() + 1) + rel[:, 1]) * (rel[:, 2].max() + 1) + rel[:, 2]
    ids = first_appearance_ids(rel)
    np.testing.assert_array_equal(ids, pd.factorize(keys)[0])
    # Order: by the first scan point of each voxel. Voxel 0 holds point 0, and a point
    # alone in a far cell (appended last) gives the last voxel.
    far = np.r_[pts, [[1000.0, 1000.0, 1000.0]]]
    out = voxel_centroids(far, 0.3)
    np.testing.assert_array_equal(out[-1], [1000.0, 1000.0, 1000.0])
    origin = pts.min(axis=0) - 0.15
    cell0 = np.floor((pts - origin) / 0.3) == np.floor((pts[0] - origin) / 0.3)
    np.testing.assert_allclose(out[0], pts[cell0.all(axis=1)].mean(axis=0), atol=1e-12)
    # A grid too large for int64 cell keys (a point 1e16 m away) still voxelises.
    huge = voxel_centroids(np.r_[pts, [[1e16, 1e16, 1e16]]], 0.3)
    assert len(huge) == len(dense) + 1
    with pytest.raises(RegistrationError, match="too many 0.3 m voxels"):
        voxel_centroids(np.r_[pts, [[1e300, 0.0, 0.0]]], 0.3)


def _checkpoint_without(tmp_path, cfg: RIENetConfig, field: str):
    """A checkpoint of cfg's model whose stored config lacks `field`, as written before it existed."""
    path = tmp_path / "old.pt"
    save_checkpoint(path, get_model(cfg), cfg)
    data = torch.load(path, weights_only=True)
    del data["model_config"][field]
    torch.save(data, path)
    return path


def test_checkpoint_without_voxel_method_means_centroid(tmp_path) -> None:
    from registration.checkpoint import load_model_weights

    cfg = RIENetConfig(**SMALL)
    path = _checkpoint_without(tmp_path, cfg, "voxel_method")
    load_checkpoint(path, cfg)  # centroid: what old checkpoints were trained on
    first = cfg.model_copy(update={"voxel_method": "first"})
    with pytest.raises(CheckpointError, match=r"old\.pt.*voxel_method \(checkpoint 'centroid', config 'first'\)"):
        Registrar(first, weights=path)
    # fine-tuning may change the input preparation, never the architecture
    load_model_weights(path, get_model(first), first, ignore=("voxel_method",))
    wider = first.model_copy(update={"emb_dims": 16})
    with pytest.raises(CheckpointError, match="emb_dims"):
        load_model_weights(path, get_model(wider), wider, ignore=("voxel_method",))


def test_propagated_edge_conv_widens_the_receptive_field_and_stays_translation_invariant() -> None:
    from registration.features import DGCNN

    rng = np.random.default_rng(0)
    xyz = rng.uniform(-10, 10, (400, 3)).astype(np.float32)
    knn = torch.from_numpy(knn_numpy(xyz, 8))[None]  # (1, 400, 8)
    idx = knn[0, :, :8].numpy()
    # a point two hops from point 0 (a neighbour of a neighbour), not one of its own neighbours
    two_hop = next(int(b) for a in idx[0] for b in idx[a] if b != 0 and b not in idx[0])
    moved = xyz.copy()
    moved[two_hop] += 0.5
    for edge_conv, sees_two_hops in (("static", False), ("propagated", True)):
        torch.manual_seed(0)
        net = DGCNN(8, [8, 8, 16, 16], 32, edge_conv).eval()
        with torch.no_grad():
            f = net(torch.from_numpy(xyz)[None], knn)  # (1, 400, 32)
            shifted = net(torch.from_numpy(xyz + np.float32([30.0, -12.0, 4.0]))[None], knn)
            f_moved = net(torch.from_numpy(moved)[None], knn)
        assert f.shape == (1, 400, 32)
        assert float((f - shifted).abs().max()) < 1e-4  # relative positions only
        assert (float((f_moved[0, 0] - f[0, 0]).abs().max()) > 1e-6) == sees_two_hops
    with pytest.raises(ValueError, match="edge_conv"):
        DGCNN(8, [8, 8], 16, "dynamic")


def test_checkpoint_without_edge_conv_means_static(tmp_path) -> None:
    cfg = RIENetConfig(**SMALL)
    path = _checkpoint_without(tmp_path, cfg, "edge_conv")
    load_checkpoint(path, cfg)
    propagated = cfg.model_copy(update={"edge_conv": "propagated"})
    with pytest.raises(CheckpointError, match=r"edge_conv \(checkpoint 'static', config 'propagated'\)"):
        Registrar(propagated, weights=path)


def test_prepared_cloud_keeps_normals_and_tree(registrar: Registrar) -> None:
    rng = np.random.default_rng(5)
    source, target = registrar.prepare(_room(rng)), registrar.prepare(_room(rng))
    res = registrar.register(source, target)
    normals = source.normals
    assert normals is not None and normals.shape == (SMALL["num_points"], 3)
    tree = target.voxel_tree()
    again = registrar.register(source, target)
    assert source.normals is normals and target.voxel_tree() is tree
    np.testing.assert_array_equal(res.covariance, again.covariance)
    np.testing.assert_allclose(normals, estimate_normals(source.points, source.knn[0, :, :16].numpy()))


@pytest.mark.parametrize("model", ["point_to_plane", "point_to_point"])
def test_fit_error_ranks_the_true_transform_first(model: str, pair) -> None:
    src, tgt, T = pair
    registrar = Registrar(RIENetConfig(**{**SMALL, "covariance_model": model}), weights=None)
    source, target = registrar.prepare(src, features=False), registrar.prepare(tgt, features=False)
    fits = []
    for shift in (0.0, 0.1, 0.3):
        moved = T.copy()
        moved[:3, 3] += shift * np.array([1.0, -1.0, 1.0]) / np.sqrt(3)
        fits.append(registrar.fit_error([moved], source, target, max_distance_m=1.0)[0])
    far = random_transform(np.random.default_rng(7), 10.0, 3.0) @ T
    far_fit = registrar.fit_error([far], source, target, max_distance_m=1.0)[0]
    # the fit degrades with the offset; point-to-point distances also carry the 0.2 m sample spacing
    f = 0.8 if model == "point_to_plane" else 0.9
    assert fits[0] < f * fits[1] < f * fits[2], fits
    assert fits[2] < far_fit <= 1.0  # capped at max_distance_m per point


def test_guided_pseudo_targets_stay_among_the_nearest_target_points(pair) -> None:
    from scipy.spatial import cKDTree

    src, tgt, T = pair
    registrar = Registrar(RIENetConfig(**{**SMALL, "n_iters_with_init": 1}), weights=None)
    source, target = registrar.prepare(src, features=False), registrar.prepare(tgt)
    guess = T.copy()
    guess[:3, 3] += [0.1, 0.1, 0.0]
    res = registrar.register(source, target, init=guess, candidates=4)
    assert np.isfinite(res.transform).all() and res.pseudo_targets.shape == (SMALL["num_points"], 3)
    # a pseudo target is a convex combination of the 4 target points nearest the moved source point:
    # it lies no farther from that point than the 4th of them
    moved = source.points @ guess[:3, :3].T + guess[:3, 3]
    d4 = cKDTree(target.points).query(moved, k=4)[0][:, -1]
    assert (np.linalg.norm(res.pseudo_targets - moved, axis=1) <= d4 + 1e-4).all()
    dense = registrar.register(source, target, init=guess)
    assert (np.linalg.norm(dense.pseudo_targets - moved, axis=1) > d4 + 1e-4).any()  # the bound is not trivial
    with pytest.raises(RegistrationError, match="candidates"):
        registrar.register(source, target, init=guess, candidates=0)


def test_source_feature_reuse_is_exact_for_a_translation_and_bounded_by_the_angle(pair) -> None:
    src, tgt, _ = pair
    registrar = Registrar(RIENetConfig(**SMALL), weights=None)
    target = registrar.prepare(tgt)
    cached, fresh = registrar.prepare(src), registrar.prepare(src, features=False)
    shift = np.eye(4)
    shift[:3, 3] = [0.7, -0.4, 0.1]
    # the DGCNN sees only edge vectors: a translated source has exactly its cached features
    a = registrar.register(cached, target, init=shift, candidates=8)
    b = registrar.register(fresh, target, init=shift, candidates=8)
    np.testing.assert_allclose(a.transform, b.transform, atol=1e-5)
    np.testing.assert_allclose(a.pseudo_targets, b.pseudo_targets, atol=1e-4)
    turn = random_transform(np.random.default_rng(3), 10.0, 0.5)
    turn[:3, :3] = Rotation.from_euler("z", 10.0, degrees=True).as_matrix()
    # beyond feature_reuse_max_deg (2 deg) the features are re-extracted at the guess
    a, b = (registrar.register(c, target, init=turn, candidates=8) for c in (cached, fresh))
    np.testing.assert_allclose(a.transform, b.transform, atol=1e-5)
    loose = Registrar(RIENetConfig(**{**SMALL, "feature_reuse_max_deg": 20.0}), weights=None)
    cached_l, fresh_l, target_l = loose.prepare(src), loose.prepare(src, features=False), loose.prepare(tgt)
    a, b = (loose.register(c, target_l, init=turn, candidates=8) for c in (cached_l, fresh_l))
    assert np.abs(a.pseudo_targets - b.pseudo_targets).max() > 1e-3  # reused unrotated features differ


def test_closed_form_eigenpairs_match_lapack() -> None:
    rng = np.random.default_rng(7)
    spread = rng.uniform(0.001, 5.0, size=(400, 1, 3))  # planes, lines, blobs
    X = rng.normal(size=(400, 17, 3)) * spread @ Rotation.random(400, random_state=8).as_matrix()
    X -= X.mean(axis=1, keepdims=True)
    S = X.transpose(0, 2, 1) @ X
    exact_plane = np.diag([4.0, 1.0, 0.0])[None]  # a zero eigenvalue along z
    S = np.concatenate([S, exact_plane, np.eye(3)[None] * 2.0])  # and an isotropic one
    vals, vec = smallest_eigenpairs(S)
    ref_vals, ref_vecs = np.linalg.eigh(S)
    np.testing.assert_allclose(vals, ref_vals, atol=1e-12 * np.abs(ref_vals).max())
    np.testing.assert_allclose(np.linalg.norm(vec, axis=1), 1.0, atol=1e-12)
    separated = (ref_vals[:, 1] - ref_vals[:, 0]) > 1e-6 * ref_vals[:, 2]  # a unique smallest direction
    assert separated.sum() >= 400
    cos = np.abs(np.sum(vec * ref_vecs[:, :, 0], axis=1))  # up to sign
    np.testing.assert_allclose(cos[separated], 1.0, atol=1e-9)
    np.testing.assert_allclose(vec[-2], [0.0, 0.0, 1.0], atol=1e-12)


def test_normals_of_a_tilted_plane_are_its_normal() -> None:
    rng = np.random.default_rng(3)
    uv = rng.uniform(-5, 5, size=(500, 2))
    R = Rotation.from_euler("xyz", [20, -35, 10], degrees=True).as_matrix()
    points = np.c_[uv, np.zeros(500)] @ R.T + [3.0, -1.0, 2.0]
    normals = estimate_normals(points, knn_numpy(points, 16))
    scale = np.linalg.norm(normals, axis=1)  # planarity (l1 - l0) / l2 = l1 / l2 on an exact plane
    assert scale.min() > 0.05 and scale.max() <= 1.0
    np.testing.assert_allclose(np.abs(normals @ R[:, 2]) / scale, 1.0, atol=1e-9)


def test_normals_far_from_the_origin_match_an_eigh_reference() -> None:
    # the scatter comes from moments of offsets to each point: no precision lost 1 km out
    rng = np.random.default_rng(11)
    points = rng.normal(size=(600, 3)) * [4.0, 3.0, 0.05] @ Rotation.random(random_state=12).as_matrix().T + [950.0, -720.0, 31.0]
    knn = knn_numpy(points, 16)
    hood = points[np.c_[np.arange(len(points)), knn]]  # (N, 17, 3)
    centred = hood - hood.mean(axis=1, keepdims=True)
    vals, vecs = np.linalg.eigh(centred.transpose(0, 2, 1) @ centred)
    expected = vecs[:, :, 0] * ((vals[:, 1] - vals[:, 0]) / vals[:, 2])[:, None]
    normals = estimate_normals(points, knn)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), np.linalg.norm(expected, axis=1), atol=1e-9)
    np.testing.assert_allclose(np.abs(np.sum(normals * expected, axis=1)), np.sum(expected**2, axis=1), atol=1e-9)
    assert np.linalg.norm(normals, axis=1).mean() > 0.5  # mostly planar: the comparison is not of zeros


def test_nearest_voxels_match_brute_force_within_the_bound() -> None:
    from registration.api import _nearest_voxels

    rng = np.random.default_rng(13)
    voxels = rng.uniform(-20, 20, size=(3000, 3))
    cloud = PreparedCloud(voxels[:10], np.arange(10), voxels, torch.zeros(1, 10, 1, dtype=torch.long), voxels[:10].mean(0))
    query = rng.uniform(-22, 22, size=(500, 3))
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    T[:3, 3] = [0.5, -0.2, 0.1]
    moved, close, nearest = _nearest_voxels(query, T, cloud, max_distance_m=1.0)
    expected_moved = query @ T[:3, :3].T + T[:3, 3]
    d = np.linalg.norm(expected_moved[:, None] - voxels[None], axis=2)  # (500, 3000)
    np.testing.assert_allclose(moved, expected_moved)
    np.testing.assert_array_equal(close, d.min(axis=1) <= 1.0)
    assert 50 < close.sum() < 500  # both cases occur
    np.testing.assert_array_equal(nearest[close], voxels[d.argmin(axis=1)][close])
    np.testing.assert_array_equal(nearest[~close], moved[~close])  # no voxel that close: the point itself

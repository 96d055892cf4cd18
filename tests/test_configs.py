"""configs/ holds only what differs from the models' defaults: each preset, and advanced.yaml's
commented opt-ins, load and set no key to its default value."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from pydantic import BaseModel

from odom.config import PipelineConfig, load_config

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
PIPELINE_PRESETS = ["sparse16.yaml"]  # train_*.yaml are training recipes, not pipeline configs


def _leaves(tree: dict, prefix: tuple[str, ...] = ()) -> list[tuple[tuple[str, ...], object]]:
    out = []
    for key, value in tree.items():
        if isinstance(value, dict) and key != "synthetic_overrides":
            out += _leaves(value, prefix + (key,))
        else:
            out.append((prefix + (key,), value))
    return out


def _default(path: tuple[str, ...]) -> object:
    node = PipelineConfig().model_dump(mode="json")
    for key in path:
        node = node[key]
    return node


def _advanced() -> dict:
    lines = [line[3:] for line in (CONFIGS / "advanced.yaml").read_text().splitlines() if line.startswith("#| ")]
    return yaml.safe_load("\n".join(lines))


def test_every_pipeline_preset_sets_only_what_differs(tmp_path: Path) -> None:
    assert sorted(p.name for p in CONFIGS.glob("*.yaml") if not p.name.startswith("train_")) == ["advanced.yaml",
                                                                                                 "sparse16.yaml"]
    for name in PIPELINE_PRESETS:
        load_config(CONFIGS / name)  # valid
        data = yaml.safe_load((CONFIGS / name).read_text())
        for path, value in _leaves(data):
            assert value != _default(path), f"{name}: {'.'.join(path)} repeats the default {value!r}"


def test_advanced_options_load_and_differ_from_the_defaults(tmp_path: Path) -> None:
    data = _advanced()
    leaves = _leaves(data)
    assert len(leaves) == 31
    for path, value in leaves:
        if path == ("registration", "preset"):
            continue  # a preset name: its values differ, checked below
        assert value != _default(path), f"advanced.yaml: {'.'.join(path)} repeats the default {value!r}"
    (tmp_path / "all.yaml").write_text(yaml.safe_dump(data))
    cfg = load_config(tmp_path / "all.yaml")
    assert cfg.registration.emb_dims != PipelineConfig().registration.emb_dims  # the paper preset took effect
    assert cfg.mapping.pose_graph.motion_prior.enabled and cfg.odometry.guided_candidates is None


def test_the_option_count() -> None:
    def count(model) -> int:
        return sum(count(v) if isinstance(v, BaseModel) else 1
                   for v in (getattr(model, f) for f in type(model).model_fields))

    assert count(PipelineConfig()) == 205


@pytest.mark.parametrize("key", ["icp_fallback", "refine_method"])
def test_options_that_added_nothing_are_gone(key: str) -> None:
    assert key not in PipelineConfig().odometry.keyframes.model_dump()


def test_rienet_runs_on_every_frame_only_where_its_schedule_or_its_role_says() -> None:
    from odom.config import apply_run_options, load_config

    default = load_config(None)
    assert default.odometry.rienet_schedule == "triggers" and default.odometry.rienet_every_frame is False
    assert apply_run_options(load_config(None), "rienet-only").odometry.rienet_every_frame is True  # its odometry
    assert apply_run_options(load_config(None), "rienet", refine=False).odometry.rienet_every_frame is True
    every = load_config(None)
    every.odometry.rienet_schedule = "every_frame"
    assert every.odometry.rienet_every_frame is True

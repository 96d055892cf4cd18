"""Unsupervised RIENet training (GeoTransformer style: model, loss and metrics are separate,
a Trainer owns the loop with train_step(batch) / val_step(batch)).

Ground truth is never used by the loss; it only feeds the validation metrics when present.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from odom.errors import CheckpointError, ConfigError
from registration.api import keep_freed_memory, resolve_device
from registration.checkpoint import load_checkpoint, load_model_weights, save_checkpoint
from registration.config import RIENetConfig, load_rienet_config
from odom.rienet_data import AugmentConfig, PairBatch, PairDataset, SourceSpec, collate, open_source
from registration.losses import LossTerms, get_loss
from registration.metrics import RegistrationEvaluator, RegistrationMetrics
from registration.model import get_model, knn_size
from registration.preprocess import Normalization

CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs"

# Model fields that change what the network sees but not its parameters (fine-tuning may change them).
INPUT_FIELDS: tuple[str, ...] = ("voxel_method", "voxel_size", "coord_scale")


class ValidationConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    sources: list[SourceSpec] = []  # held-apart data only; never the evaluation sequence
    gaps: list[int] = [10]
    pairs_per_gap: int = Field(8, ge=1)  # per sequence
    every_steps: int = Field(100, ge=1)


class TrainConfig(BaseModel):
    """A training run; the RIENet model comes from `model` (preset or YAML) plus `overrides`."""

    model_config = ConfigDict(extra="forbid")

    model: str = "fast"
    overrides: dict[str, Any] = {}
    sources: list[SourceSpec] = []
    validation: ValidationConfig = ValidationConfig()
    min_gap: int = Field(1, ge=1)
    max_gap: int = Field(10, ge=1)
    augment: AugmentConfig = AugmentConfig()
    batch_size: int = Field(2, ge=1)
    lr: float = Field(1e-3, gt=0.0)
    weight_decay: float = Field(1e-4, ge=0.0)
    # lr(step) = lr * schedule; "step": times lr_gamma at each of lr_milestones (steps)
    schedule: Literal["constant", "step", "cosine"] = "step"
    lr_milestones: list[int] = [2000, 4000]
    lr_gamma: float = 0.1
    warmup_steps: int = Field(0, ge=0)
    grad_clip: float | None = 10.0
    max_steps: int = Field(1000, ge=1)
    max_minutes: float | None = None  # wall-clock budget: stop cleanly and save
    checkpoint_every: int = Field(100, ge=1)
    keep_steps: list[int] = []  # also save the weights at these steps (same-budget ablation baselines)
    out_dir: str = "runs/rienet"
    cache_dir: str | None = None  # synthetic cache (default: odom.datasets.default_cache_dir())
    device: Literal["auto", "cpu", "cuda"] = "cpu"
    num_threads: int | None = None  # torch.set_num_threads; None leaves torch's default
    seed: int = 0

    def rienet_config(self) -> RIENetConfig:
        base = load_rienet_config(self.model)
        try:
            return RIENetConfig(**{**base.model_dump(), **self.overrides, "device": self.device})
        except ValidationError as exc:
            raise ConfigError(f"invalid RIENet overrides {self.overrides}: {exc}") from exc


def load_train_config(preset_or_path: str | Path) -> TrainConfig:
    """A preset name (configs/train_<preset>.yaml) or a YAML path."""
    path = Path(preset_or_path)
    if not (path.suffix in (".yaml", ".yml") or path.exists()):
        path = CONFIG_DIR / f"train_{preset_or_path}.yaml"
    if not path.is_file():
        raise ConfigError(f"{path}: training config not found")
    try:
        data = yaml.safe_load(path.read_text()) or {}
        return TrainConfig(**data)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: invalid YAML ({exc})") from exc
    except (ValidationError, TypeError) as exc:
        raise ConfigError(f"{path}: invalid training config: {exc}") from exc


def lr_factor(config: TrainConfig, step: int) -> float:
    warm = min(1.0, (step + 1) / config.warmup_steps) if config.warmup_steps else 1.0
    if config.schedule == "constant":
        return warm
    if config.schedule == "cosine":
        return warm * 0.5 * (1.0 + math.cos(math.pi * min(step, config.max_steps) / config.max_steps))
    return warm * config.lr_gamma ** sum(step >= m for m in config.lr_milestones)


@dataclass
class ValResult:
    step: int
    loss: float
    metrics: RegistrationMetrics | None  # None when no validation pair has ground truth

    @property
    def score(self) -> float:
        """Lower is better: the metric score with ground truth, the loss otherwise."""
        return self.metrics.score if self.metrics is not None else self.loss

    def as_dict(self) -> dict:
        return {"step": self.step, "loss": self.loss, **(self.metrics.as_dict() if self.metrics else {})}

    @classmethod
    def from_dict(cls, d: dict) -> ValResult:
        """The inverse of as_dict (metrics when it holds them)."""
        metrics = None
        if "mie_r_deg" in d:
            metrics = RegistrationMetrics(**{k: d[k] for k in ("mae_r_deg", "mae_t_m", "mie_r_deg", "mie_t_m", "pairs")})
        return cls(d["step"], d["loss"], metrics)


@dataclass
class TrainSummary:
    steps: int
    wall_s: float
    best: ValResult | None
    history: list[dict] = field(default_factory=list)  # validation results, one dict per run
    stopped_by: str = "max_steps"
    steps_per_hour: float = 0.0  # this run's training rate (validation included)


class TrainData:
    """A run's training pairs and fixed validation batches, opened on first use with the model's
    input preparation (voxelisation, point count, kNN size, coordinate scale)."""

    def __init__(self, config: TrainConfig, rienet: RIENetConfig) -> None:
        self.config = config
        self.rienet = rienet
        self._train: PairDataset | None = None
        self._val: list[PairBatch] | None = None

    def dataset(self, sources: list[SourceSpec], seed: int) -> PairDataset:
        cache = Path(self.config.cache_dir) if self.config.cache_dir else None
        r = self.rienet
        return PairDataset(
            [open_source(s, cache) for s in sources],
            r.voxel_size,
            r.num_points,
            knn_size(r),
            self.config.min_gap,
            self.config.max_gap,
            self.config.augment,
            r.coord_scale,
            r.min_points,
            seed,
            [s.weight for s in sources],
            r.voxel_method,
        )

    @property
    def train(self) -> PairDataset:
        if self._train is None:
            if not self.config.sources:
                raise ConfigError("no training sources: give at least one (kitti/NN, synthetic/NAME or a scan folder)")
            self._train = self.dataset(self.config.sources, self.config.seed)
        return self._train

    @property
    def val_batches(self) -> list[PairBatch]:
        if self._val is None:
            self._val = []
            if self.config.validation.sources:
                data = self.dataset(self.config.validation.sources, self.config.seed + 1)
                samples = [p for g in self.config.validation.gaps for p in data.fixed_pairs(g, self.config.validation.pairs_per_gap)]
                bs = self.config.batch_size
                self._val = [collate(samples[i : i + bs]) for i in range(0, len(samples), bs)]
        return self._val

    def batch(self, step: int) -> tuple[int, PairBatch]:
        """(epoch, batch) of a step: samples (epoch, index) for index in the step's slice; one
        epoch = len(dataset) samples."""
        data, bs = self.train, self.config.batch_size
        per_epoch = max(1, len(data) // bs)
        epoch, k = divmod(step, per_epoch)
        return epoch, collate([data.sample(epoch, k * bs + b) for b in range(bs)])


class Trainer:
    """The training loop of a TrainConfig: model, loss, optimiser, schedule, checkpoints, with its
    data from TrainData."""

    def __init__(self, config: TrainConfig) -> None:
        self.config = config
        if config.num_threads is not None:
            torch.set_num_threads(config.num_threads)
        self.rienet = config.rienet_config()
        self.device = resolve_device(config.device)
        if self.rienet.keep_freed_memory and self.device.type == "cpu":
            keep_freed_memory()  # reuse the freed (B, N, M) maps: page faults cost ~40% on CPU
        torch.manual_seed(config.seed)
        self.model = get_model(self.rienet).to(self.device)
        self.loss = get_loss(self.rienet)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(self.optimizer, lambda s: lr_factor(config, s))
        self.step = 0
        self.epoch = 0
        self.history: list[dict] = []
        self.best: ValResult | None = None
        self.out_dir = Path(config.out_dir)
        self.data = TrainData(config, self.rienet)

    # -- data ----------------------------------------------------------------------------------
    @property
    def train_data(self) -> PairDataset:
        return self.data.train

    @property
    def val_batches(self) -> list[PairBatch]:
        return self.data.val_batches

    def next_batch(self) -> PairBatch:
        """This step's batch (see TrainData.batch); sets the epoch it belongs to."""
        self.epoch, batch = self.data.batch(self.step)
        return batch

    # -- steps ---------------------------------------------------------------------------------
    def _forward(self, batch: PairBatch):
        b = batch.to(self.device)
        return self.model(b.source, b.target, b.source_knn, b.target_knn)

    def train_step(self, batch: PairBatch) -> LossTerms:
        self.model.train()
        terms = self.loss(self._forward(batch))
        self.optimizer.zero_grad(set_to_none=True)
        terms.total.backward()
        if self.config.grad_clip is not None:
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.config.grad_clip)
        self.optimizer.step()
        self.scheduler.step()
        self.step += 1
        return terms

    @torch.no_grad()
    def val_step(self, batch: PairBatch) -> tuple[LossTerms, np.ndarray]:
        """Loss terms and the (B, 4, 4) metric estimates T_target_source."""
        self.model.eval()
        out = self._forward(batch)
        terms = self.loss(out)
        R = out.rotation.double().cpu().numpy()
        t = out.translation.double().cpu().numpy()
        est = []
        for b in range(len(R)):
            T_n = np.eye(4)
            T_n[:3, :3], T_n[:3, 3] = R[b], t[b]
            est.append(Normalization(batch.centers[b], float(batch.scales[b])).to_metric(T_n))
        return terms, np.stack(est)

    def validate(self) -> ValResult | None:
        batches = self.val_batches
        if not batches:
            return None
        evaluator, losses = RegistrationEvaluator(), []
        for batch in batches:
            terms, T_est = self.val_step(batch)
            losses.append(float(terms.total))
            if batch.T_gt is not None:
                evaluator.update(T_est, batch.T_gt)
        return ValResult(self.step, float(np.mean(losses)), evaluator.compute())

    # -- checkpoints ---------------------------------------------------------------------------
    def state(self) -> dict:
        return {
            "kind": "train-state",
            "step": self.step,
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "rng": torch.get_rng_state(),
            "train_config": self.config.model_dump(mode="json"),
            "history": self.history,
            "best": None if self.best is None else self.best.as_dict(),
        }

    def save(self, path: str | Path) -> None:
        """Full training state (model, optimiser, scheduler, step, config): resumable."""
        save_checkpoint(path, self.model, self.rienet, extra=self.state())

    def save_weights(self, path: str | Path, val: ValResult | None = None) -> None:
        """Model only (what Registrar loads), with provenance in `extra`."""
        extra = {"kind": "weights", "step": self.step, "train_config": self.config.model_dump(mode="json")}
        if val is not None:
            extra["val"] = val.as_dict()
        save_checkpoint(path, self.model, self.rienet, extra=extra)

    def init_weights(self, path: str | Path) -> None:
        """Start from a checkpoint's weights (fine-tuning): fresh optimiser, step 0.

        Only the input preparation may differ from the checkpoint's config, since it
        leaves the parameter shapes alone.
        """
        load_model_weights(path, self.model, self.rienet, ignore=INPUT_FIELDS)

    def resume(self, path: str | Path) -> None:
        data = load_checkpoint(path, self.rienet)
        extra = data.get("extra") or {}
        if extra.get("kind") != "train-state":
            raise CheckpointError(f"{path}: holds weights only, not a resumable training state")
        self.model.load_state_dict(data["state_dict"])
        self.optimizer.load_state_dict(extra["optimizer"])
        self.scheduler.load_state_dict(extra["scheduler"])
        torch.set_rng_state(extra["rng"])
        self.step = int(extra["step"])
        self.history = list(extra.get("history", []))
        best = extra.get("best")
        if best is not None:
            self.best = ValResult.from_dict(best)

    # -- loop ----------------------------------------------------------------------------------
    def _validate_and_keep_best(self) -> ValResult | None:
        val = self.validate()
        if val is None:
            return None
        self.history.append({**val.as_dict(), "wall_s": round(time.perf_counter() - self._t0 + self._wall0, 1)})
        if self.best is None or val.score < self.best.score:
            self.best = val
            self.save_weights(self.out_dir / "best.pt", val)
        return val

    def fit(self, progress: bool = True) -> TrainSummary:
        from tqdm import tqdm

        cfg = self.config
        self.out_dir.mkdir(parents=True, exist_ok=True)
        (self.out_dir / "train_config.yaml").write_text(yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False))
        self._t0 = time.perf_counter()
        self._wall0 = float(self.history[-1]["wall_s"]) if self.history else 0.0
        deadline = None if cfg.max_minutes is None else self._t0 + 60.0 * cfg.max_minutes
        if self.step == 0:
            self._validate_and_keep_best()  # the untrained baseline of the curve
        bar = tqdm(total=cfg.max_steps, initial=self.step, disable=not progress, dynamic_ncols=True, mininterval=2.0)
        stopped_by = "max_steps"
        last_saved = first_step = self.step
        while self.step < cfg.max_steps:
            if deadline is not None and time.perf_counter() > deadline:
                stopped_by = "max_minutes"
                break
            terms = self.train_step(self.next_batch())
            f = terms.as_floats()
            bar.update(1)
            rate = (self.step - first_step) / max(time.perf_counter() - self._t0, 1e-9) * 3600.0
            bar.set_postfix(loss=f"{f['total']:.3f}", lg=f"{f['global_alignment']:.3f}", ln=f"{f['neighbourhood_consensus']:.3f}",
                            ls=f"{f['spatial_consistency']:.3f}", lr=f"{self.scheduler.get_last_lr()[0]:.1e}",
                            steps_per_h=f"{rate:.0f}", refresh=False)
            if self.step % cfg.validation.every_steps == 0:
                val = self._validate_and_keep_best()
                if val is not None:
                    m = val.metrics
                    bar.write(f"step {self.step}: val loss {val.loss:.4f}" + (
                        f", MIE(R) {m.mie_r_deg:.3f} deg, MIE(t) {m.mie_t_m:.3f} m, MAE(R) {m.mae_r_deg:.3f} deg, MAE(t) {m.mae_t_m:.3f} m" if m else ""))
            if self.step in cfg.keep_steps:
                self.save_weights(self.out_dir / f"step{self.step:06d}.pt")
            if self.step % cfg.checkpoint_every == 0:
                self.save(self.out_dir / "last.pt")
                last_saved = self.step
        bar.close()
        if self.history and self.history[-1]["step"] != self.step:
            self._validate_and_keep_best()
        if last_saved != self.step or not (self.out_dir / "last.pt").exists():
            self.save(self.out_dir / "last.pt")
        if self.best is None:  # no validation data: the last model is the one to ship
            self.save_weights(self.out_dir / "best.pt")
        run_s = time.perf_counter() - self._t0
        wall = run_s + self._wall0
        rate = (self.step - first_step) / max(run_s, 1e-9) * 3600.0
        return TrainSummary(self.step, wall, self.best, list(self.history), stopped_by, rate)

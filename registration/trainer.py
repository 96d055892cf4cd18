"""RIENet training on packs (torch and numpy only, so the same loop runs on a bare GPU machine).

GeoTransformer's contract: `train_step(batch)` and `val_step(batch)`; model, losses and metrics
live in their own modules. The paper's unsupervised losses are always on; the teacher's losses
(kiss-icp's trajectory over the unlabelled scans, no ground truth) are added when configured.
Ground truth, where a validation pack has it, feeds the metrics only.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from registration.errors import CheckpointError, ConfigError
from registration.checkpoint import load_checkpoint, save_checkpoint
from registration.fields import MODEL_FIELD_DEFAULTS, MODEL_FIELDS
from registration.losses import RIENetLoss, TeacherLoss, get_loss
from registration.metrics import correspondence_right, inlier_metrics, pair_rotation_deg
from registration.model import RIENetOutput, get_model, knn_size
from registration.pack import TrainPack, load_pack
from registration.pairs import PairSampler, SamplerSettings, TrainBatch, network_motion, validation_batches
from registration.ransac import best_consensus


class ModelSpec:
    """RIENet config fields as attributes (what get_model and checkpoints read), from a plain dict:
    the pydantic RIENetConfig's dump on the CPU, a JSON file in the GPU kit."""

    def __init__(self, fields: dict) -> None:
        self._fields = {**MODEL_FIELD_DEFAULTS, **fields}  # older checkpoints lack the later fields

    def __getattr__(self, name: str):
        try:
            return self.__dict__["_fields"][name]
        except KeyError:
            raise AttributeError(name) from None

    def model_fields_dict(self) -> dict:
        return {name: self._fields[name] for name in MODEL_FIELDS}

    def model_dump(self) -> dict:
        return dict(self._fields)


@dataclass
class TeacherWeights:
    pose: float = 1.0
    correspondence: float = 1.0
    inlier: float = 1.0


@dataclass
class PackTrainSettings:
    train_packs: list[str]  # "file.npz" or "file.npz:seqA,seqB" (those sequences only)
    val_packs: list[str] = field(default_factory=list)
    sampler: SamplerSettings = field(default_factory=SamplerSettings)
    teacher: TeacherWeights | None = field(default_factory=TeacherWeights)  # None: the paper's losses alone
    paper_weight: float = 1.0
    val_global_gap: int = 10
    val_guided_gap: int = 1
    val_pairs: int = 8  # per sequence and regime
    # the no-guess validation pairs' estimate: "svd" (the network's own) or "ransac", the consensus over
    # its mutual best matches that RIENetConfig.global_estimator selects at inference
    val_global_estimator: str = "svd"
    val_every: int = 200
    batch_size: int = 2
    lr: float = 1e-3
    weight_decay: float = 1e-4
    lr_milestones: list[int] = field(default_factory=lambda: [40000])
    lr_gamma: float = 0.1
    grad_clip: float | None = 10.0
    max_steps: int = 100000
    max_minutes: float | None = None
    checkpoint_minutes: float = 5.0
    out_dir: str = "runs/rienet"
    device: str = "cpu"
    num_threads: int | None = None
    seed: int = 0

    @classmethod
    def from_dict(cls, data: dict) -> "PackTrainSettings":
        data = dict(data)
        data["sampler"] = SamplerSettings(**data.get("sampler", {}))
        teacher = data.get("teacher", {})
        data["teacher"] = None if teacher is None else TeacherWeights(**teacher)
        try:
            settings = cls(**data)
        except TypeError as exc:
            raise ConfigError(f"invalid pack training settings: {exc}") from exc
        if settings.val_global_estimator not in ("svd", "ransac"):
            raise ConfigError(f"val_global_estimator must be svd or ransac, got {settings.val_global_estimator!r}")
        return settings


def open_packs(specs: list[str]) -> TrainPack:
    seqs, voxel = [], None
    for spec in specs:
        path, _, names = spec.partition(":")
        pack = load_pack(path)
        if names:
            pack = pack.subset(names.split(","))
        if voxel is not None and abs(pack.voxel_size - voxel) > 1e-9:
            raise ConfigError(f"{path}: voxel size {pack.voxel_size} m differs from the other packs' {voxel} m")
        voxel = pack.voxel_size
        seqs.extend(pack.sequences)
    return TrainPack(seqs, voxel or 0.0)


@dataclass
class SetMetrics:
    """One validation set (a regime at one gap): errors against its reference and the inlier AUC."""

    name: str
    reference: str  # "gt" or "teacher"
    mie_r_deg: float
    mie_t_m: float
    inlier_auc: float
    right_fraction: float
    mean_weight: float
    loss: float
    pairs: int

    @property
    def score(self) -> float:
        auc = 0.5 if np.isnan(self.inlier_auc) else self.inlier_auc
        return self.mie_r_deg + 10.0 * self.mie_t_m + 10.0 * (1.0 - auc)


@dataclass
class Validation:
    step: int
    sets: list[SetMetrics]
    wall_s: float

    @property
    def score(self) -> float:
        """Lower is better: the mean over sets of MIE(R) deg + 10 MIE(t) m + 10 (1 - AUC)."""
        return float(np.mean([s.score for s in self.sets]))

    def as_dict(self) -> dict:
        return {"step": self.step, "wall_s": self.wall_s, "score": self.score, "sets": [asdict(s) for s in self.sets]}


def _metric_transforms(out: RIENetOutput, centers: np.ndarray) -> np.ndarray:
    """(B, 4, 4) metric estimates from the network frame x_n = x - center."""
    T_n = np.tile(np.eye(4), (len(centers), 1, 1))
    T_n[:, :3, :3] = out.rotation.double().cpu().numpy()
    T_n[:, :3, 3] = out.translation.double().cpu().numpy()
    return network_motion(T_n, -centers)


def _consensus_transforms(out: RIENetOutput, src: np.ndarray, tgt: np.ndarray, T: np.ndarray) -> np.ndarray:
    """(B, 4, 4) metric estimates of registration.ransac.best_consensus (its defaults) over each
    iteration's map; T's where none fits. src (B, N, 3), tgt (B, M, 3) metric."""
    T = T.copy()
    for b in range(len(T)):
        fit = best_consensus([it.matching[b] for it in out.iterations], src[b], tgt[b])
        if fit is not None:
            T[b] = fit.transform
    return T


class PackTrainer:
    def __init__(self, settings: PackTrainSettings, rienet) -> None:
        """`rienet`: a RIENetConfig or a ModelSpec (attributes get_model reads, model_fields_dict, model_dump)."""
        if rienet.coord_scale != 1.0:
            raise ConfigError("pack training works in metres: coord_scale must be 1")
        self.settings = settings
        if settings.num_threads is not None:
            torch.set_num_threads(settings.num_threads)
        self.rienet = rienet
        self.device = torch.device(settings.device if settings.device != "auto" else ("cuda" if torch.cuda.is_available() else "cpu"))
        torch.manual_seed(settings.seed)
        self.model = get_model(rienet).to(self.device)
        self.loss: RIENetLoss = get_loss(rienet)
        tw = settings.teacher
        self.teacher = None if tw is None else TeacherLoss(tw.pose, tw.correspondence, tw.inlier)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=settings.lr, weight_decay=settings.weight_decay)
        self.step = 0
        self.history: list[dict] = []
        self.best: dict | None = None
        self.out_dir = Path(settings.out_dir)
        sampler = SamplerSettings(**{**asdict(settings.sampler), "knn": knn_size(rienet), "num_points": rienet.num_points})
        self.sampler_settings = sampler
        self.sampler = PairSampler(open_packs(settings.train_packs), sampler)
        self._val: list[tuple[str, list[TrainBatch]]] | None = None
        self._wall0 = 0.0  # wall time of earlier runs of this training (resumed)
        self._t0 = time.perf_counter()

    # -- learning rate ---------------------------------------------------------------------------
    def lr_at(self, step: int) -> float:
        s = self.settings
        return s.lr * s.lr_gamma ** sum(step >= m for m in s.lr_milestones)

    # -- steps -----------------------------------------------------------------------------------
    def forward(self, batch: TrainBatch) -> RIENetOutput:
        src, tgt, src_knn, tgt_knn = batch.inputs(self.device)
        if batch.guided:
            return self.model(src, tgt, src_knn, tgt_knn, candidates=batch.candidates, n_iters=self.rienet.n_iters_with_init)
        return self.model(src, tgt, src_knn, tgt_knn)

    def losses(self, batch: TrainBatch, out: RIENetOutput) -> tuple[torch.Tensor, dict[str, float]]:
        terms = self.loss(out)
        total = self.settings.paper_weight * terms.total
        floats = terms.as_floats()
        if self.teacher is not None and batch.T_teacher is not None:
            t = self.teacher(out, batch.source.to(self.device), batch.T_teacher.to(self.device))
            total = total + t.total
            floats.update(t.as_floats())
        floats["loss"] = float(total.detach())
        return total, floats

    def train_step(self, batch: TrainBatch) -> dict[str, float]:
        self.model.train()
        for group in self.optimizer.param_groups:
            group["lr"] = self.lr_at(self.step)
        total, floats = self.losses(batch, self.forward(batch))
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        if self.settings.grad_clip is not None:
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.settings.grad_clip)
        self.optimizer.step()
        self.step += 1
        return floats

    @torch.no_grad()
    def val_step(self, batch: TrainBatch) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """Metric estimates (B, 4, 4), the last iteration's weights (B, N) and whether each
        correspondence is right against the batch's reference (B, N), and the loss."""
        self.model.eval()
        out = self.forward(batch)
        _, floats = self.losses(batch, out)
        last = out.iterations[-1]
        c = batch.centers[:, None, :]
        src = batch.source.double().numpy() + c
        pseudo = last.pseudo_target.double().cpu().numpy() + c
        right = correspondence_right(src, pseudo, batch.reference)
        T = _metric_transforms(out, batch.centers)
        if not batch.guided and self.settings.val_global_estimator == "ransac":
            T = _consensus_transforms(out, src, batch.target.double().numpy() + c, T)
        return T, last.weights.double().cpu().numpy(), right, floats["loss"]

    # -- validation ------------------------------------------------------------------------------
    def val_sets(self) -> list[tuple[str, list[TrainBatch]]]:
        if self._val is None:
            s, self._val = self.settings, []
            if s.val_packs:
                pack = open_packs(s.val_packs)
                for seq in pack.sequences:
                    one = TrainPack([seq], pack.voxel_size)
                    for guided, gap in ((False, s.val_global_gap), (True, s.val_guided_gap)):
                        batches = validation_batches(one, self.sampler_settings, gap, s.val_pairs, guided, s.batch_size)
                        if batches:
                            self._val.append((f"{seq.name}/{'guided' if guided else 'global'}{gap}", batches))
        return self._val

    def validate(self) -> Validation | None:
        sets = []
        for name, batches in self.val_sets():
            T_est, T_ref, weights, right, losses = [], [], [], [], []
            for batch in batches:
                T, w, r, loss = self.val_step(batch)
                T_est.append(T)
                T_ref.append(batch.reference)
                weights.append(w)
                right.append(r)
                losses.append(loss)
            T_est, T_ref = np.concatenate(T_est), np.concatenate(T_ref)
            inl = inlier_metrics(np.concatenate(weights), np.concatenate(right))
            reference = "gt" if batches[0].T_gt is not None else "teacher"
            sets.append(SetMetrics(name, reference, float(np.mean(pair_rotation_deg(T_est, T_ref))),
                                   float(np.mean(np.linalg.norm(T_est[:, :3, 3] - T_ref[:, :3, 3], axis=1))),
                                   inl.inlier_auc, inl.right_fraction, inl.mean_weight, float(np.mean(losses)), len(T_est)))
        if not sets:
            return None
        return Validation(self.step, sets, round(self.wall_s(), 1))

    # -- checkpoints -----------------------------------------------------------------------------
    def wall_s(self) -> float:
        return self._wall0 + time.perf_counter() - self._t0

    def state(self) -> dict:
        return {
            "kind": "train-state",
            "step": self.step,
            "wall_s": self.wall_s(),
            "optimizer": self.optimizer.state_dict(),
            "rng": torch.get_rng_state(),
            "settings": asdict(self.settings),
            "history": self.history,
            "best": self.best,
        }

    def _write(self, path: str | Path, extra: dict) -> None:
        path = Path(path)
        tmp = path.with_name(path.name + ".part")
        save_checkpoint(tmp, self.model, self.rienet, extra=extra)
        tmp.replace(path)  # never half written

    def save(self, path: str | Path) -> None:
        """The resumable state."""
        self._write(path, self.state())

    def save_weights(self, path: str | Path, val: Validation | None) -> None:
        self._write(path, {"kind": "weights", "step": self.step, "settings": asdict(self.settings),
                           "val": None if val is None else val.as_dict()})

    def resume(self, path: str | Path) -> None:
        data = load_checkpoint(path, self.rienet)
        extra = data.get("extra") or {}
        if extra.get("kind") != "train-state" or "settings" not in extra:
            raise CheckpointError(f"{path}: not a resumable pack-training state")
        self.model.load_state_dict(data["state_dict"])
        self.optimizer.load_state_dict(extra["optimizer"])
        torch.set_rng_state(extra["rng"])
        self.step = int(extra["step"])
        self._wall0 = float(extra.get("wall_s", 0.0))
        self.history = list(extra.get("history", []))
        saved = extra["settings"]
        keys = ("val_packs", "val_global_gap", "val_guided_gap", "val_pairs", "val_global_estimator")
        same_validation = all(saved.get(k, PackTrainSettings.__dataclass_fields__[k].default) == getattr(self.settings, k)
                              for k in keys)
        # a best scored on other validation sets does not compare: the next validation sets it anew
        self.best = extra.get("best") if same_validation else None

    def init_weights(self, path: str | Path, ignore: tuple[str, ...] = ()) -> None:
        data = load_checkpoint(path, self.rienet, ignore)
        self.model.load_state_dict(data["state_dict"], strict=True)


@dataclass
class FitSummary:
    steps: int
    wall_s: float
    stopped_by: str  # "max_steps", "max_minutes" or "stop_file"
    best: dict | None


def fit(trainer: PackTrainer, on_step=None, on_validation=None) -> FitSummary:
    """Train until max_steps or the wall-clock budget, validating every val_every steps (best.pt on
    a better score) and saving the resumable state every checkpoint_minutes and at the end.

    on_step(step, floats) and on_validation(Validation) report progress (a bar, a log line).
    """
    s = trainer.settings
    out = trainer.out_dir
    out.mkdir(parents=True, exist_ok=True)
    (out / "settings.json").write_text(json.dumps(asdict(s), indent=1) + "\n")
    trainer._t0 = time.perf_counter()
    deadline = None if s.max_minutes is None else trainer._t0 + 60.0 * s.max_minutes
    last_save = time.perf_counter()

    def validate() -> None:
        val = trainer.validate()
        if val is None:
            return
        trainer.history.append(val.as_dict())
        (out / "history.json").write_text(json.dumps(trainer.history, indent=1) + "\n")
        if trainer.best is None or val.score < trainer.best["score"]:
            trainer.best = {"step": val.step, "score": val.score}
            trainer.save_weights(out / "best.pt", val)
        if on_validation is not None:
            on_validation(val)

    if trainer.step == 0:
        validate()  # the curve's starting point
    stopped_by = "max_steps"
    stop_file = out / "STOP"  # `touch OUT/STOP` ends a background run cleanly at the next step
    try:
        while trainer.step < s.max_steps:
            if deadline is not None and time.perf_counter() > deadline:
                stopped_by = "max_minutes"
                break
            if stop_file.exists():
                stop_file.unlink()
                stopped_by = "stop_file"
                break
            floats = trainer.train_step(trainer.sampler.batch(trainer.step, s.batch_size))
            if on_step is not None:
                on_step(trainer.step, floats)
            if trainer.step % s.val_every == 0:
                validate()
            if time.perf_counter() - last_save > 60.0 * s.checkpoint_minutes:
                trainer.save(out / "last.pt")
                last_save = time.perf_counter()
    except KeyboardInterrupt:
        trainer.save(out / "last.pt")  # Ctrl-C keeps every step done
        raise
    if not trainer.history or trainer.history[-1]["step"] != trainer.step:
        validate()
    trainer.save(out / "last.pt")
    if trainer.best is None:
        trainer.save_weights(out / "best.pt", None)
    return FitSummary(trainer.step, trainer.wall_s(), stopped_by, trainer.best)

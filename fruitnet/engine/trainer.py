"""The training loop: experiment config in, run folder (config, results.csv, plots, weights) out.

One optimizer step per batch by default (see :mod:`fruitnet.engine.optim` for the nominal-batch
choice), warm-up then linear/cosine decay, EMA, gradient clipping at norm 10, AMP on CUDA,
early stopping on fitness ``0.1·mAP50 + 0.9·mAP50-95``, mosaic closed for the last
``augment.close_mosaic`` epochs. Runs are deterministic for a seed: every sample's augmentation
and the shuffle order depend only on ``(seed, epoch)``, so ``--resume`` from ``last.pt`` reaches
the same weights as an uninterrupted run (``best.pt``, weights only, is refused; a new
``train.epochs`` extends or shortens the run). Under ``torchrun`` the model is wrapped in
DistributedDataParallel, each rank reads its shard, and rank 0 validates, logs and saves.

Bad input is refused before the run folder exists (device, input size, data splits: their
validation summary is printed first); a run that fails before its first checkpoint removes its
new folder, and stale ``.*.tmp`` files of killed checkpoint writes go when a run (re)starts.

Example:
    >>> result = train("configs/experiments/default.yaml", ["epochs=1"])  # doctest: +SKIP
    >>> result.run_dir, result.metrics["map50"]  # doctest: +SKIP
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn as nn

from fruitnet.config import Override, check_imgsz
from fruitnet.data.config import load_data_config, resolve_data
from fruitnet.data.dataset import build_dataset
from fruitnet.data.loader import build_dataloader, to_model_input
from fruitnet.data.validate import check_training_splits
from fruitnet.device import cpu_threads, resolve_device, torch_threads
from fruitnet.engine import distributed as dist
from fruitnet.engine.ema import ModelEMA, unwrap
from fruitnet.engine.experiment import load_experiment
from fruitnet.engine.final_plots import final_plots
from fruitnet.engine.logger import ResultsCSV, describe, metric_columns, metrics_line, progress
from fruitnet.engine.memory_format import choose_channels_last
from fruitnet.engine.optim import Schedule, accumulation, build_optimizer
from fruitnet.engine.trainer_state import (
    auto_workers,
    check_project,
    init_seeds,
    new_run_dir,
    nothing_to_resume,
    prepare_run_dir,
    remove_unfinished_run,
    resume_state,
    rng_state,
    set_rng_state,
    write_error,
)
from fruitnet.errors import ConfigError, TrainingError
from fruitnet.evaluation.validator import Validator
from fruitnet.models.builder import build_model
from fruitnet.models.checkpoint import save_checkpoint
from fruitnet.precision import as_float, resolve_precision

Callback = Callable[["Trainer"], None]


@dataclass
class TrainResult:
    """What :func:`train` returns."""

    run_dir: Path
    last: Path | None
    best: Path | None
    metrics: dict[str, Any] = field(default_factory=dict)  # of the best epoch
    epochs_run: int = 0
    stopped_early: bool = False
    train_seconds: float = 0.0  # wall time of fit(), validation included
    images_per_second: float = 0.0  # training images per second of the training passes alone


class Trainer:
    """Trains one experiment.

    Args:
        cfg: A resolved experiment (:func:`~fruitnet.engine.experiment.load_experiment`);
            ``train.imgsz`` is rounded up to the model stride in place.
        run_dir: The run folder (created by :func:`train`, which sets it after the trainer is
            built, so a refused run never makes one); ``None`` on non-main ranks. Nothing is
            written into it before :meth:`fit`.
        callbacks: Event name → functions called with the trainer: ``on_epoch_start``,
            ``on_batch_start``, ``on_epoch_end``, ``on_train_end``. Setting ``trainer.stop``
            ends training after the current epoch.
        resume: A loaded ``last.pt`` to continue from.
    """

    def __init__(
        self,
        cfg: dict[str, Any],
        run_dir: Path | None,
        callbacks: Mapping[str, Iterable[Callback]] | None = None,
        resume: dict[str, Any] | None = None,
    ) -> None:
        self.cfg, self.hyp, self.run_dir = cfg, cfg["train"], run_dir
        self.callbacks = {k: list(v) for k, v in (callbacks or {}).items()}
        self.device = resolve_device(self.hyp["device"])
        self.dist = dist.setup(self.device)
        if self.dist.enabled and self.device.type == "cuda":
            self.device = torch.device("cuda", self.dist.local_rank)
        self.main = self.dist.is_main
        workers = auto_workers(self.hyp["workers"], self.dist.world_size)
        # Applied while fit() runs and restored after: training never changes the process.
        self.threads = (
            cpu_threads(workers, self.hyp["threads"], self.dist.world_size)
            if self.device.type == "cpu"
            else None
        )
        init_seeds(int(self.hyp["seed"]))
        data = load_data_config(cfg["data"])
        self.epochs = int(self.hyp["epochs"])
        model_cfg = cfg["model"]
        model = build_model(
            model_cfg["cfg"], nc=data.nc, scale=model_cfg.get("scale"), names=data.names
        )
        stride = int(model.stride.max())
        self.imgsz = check_imgsz(self.hyp["imgsz"], stride, "train.imgsz")
        self.hyp["imgsz"] = self.imgsz  # what config.yaml and the checkpoints record
        if self.hyp["bn_momentum"] is not None:
            for m in model.modules():
                if isinstance(m, nn.modules.batchnorm._BatchNorm):
                    m.momentum = float(self.hyp["bn_momentum"])
        self.model_yaml = model.config()
        self.precision = resolve_precision(self.hyp["amp"], self.device)
        if self.precision.notice and self.main:
            print(f"amp: {self.precision.notice}", file=sys.stderr)
        model = model.to(self.device)
        with torch_threads(self.threads):  # probed with the threads training will use
            self.channels_last, self.format_reason = choose_channels_last(
                self.hyp["channels_last"], model, imgsz=self.imgsz, batch=int(self.hyp["batch"]),
                precision=self.precision, model_yaml=self.model_yaml,
                threads=self.threads or torch.get_num_threads(),
            )  # fmt: skip
        if self.dist.enabled:  # every rank in rank 0's format (they would round differently)
            self.channels_last = dist.broadcast_flag(self.channels_last)
        fmt = torch.channels_last if self.channels_last else torch.contiguous_format
        model = model.to(memory_format=fmt)
        overlap = bool(self.hyp["overlap_mask"])
        self.criterion = model.head.build_loss(
            {**self.hyp["loss"], "imgsz": self.imgsz, "overlap_mask": overlap}
        ).to(self.device)
        self.loss_names = tuple(getattr(self.criterion, "loss_names", model.head.loss_names))
        self.mask_count = int(model.head.mask_count)
        self.train_set = build_dataset(
            data, "train", self.imgsz, augment=cfg["augment"], training=True, stride=stride,
            use_masks=self.mask_count > 0, use_amodal=self.mask_count > 1,
            overlap_mask=overlap, mask_ratio=int(self.hyp["mask_ratio"]),
        )  # fmt: skip
        batch, seed = int(self.hyp["batch"]), int(self.hyp["seed"])
        self.train_loader = build_dataloader(
            self.train_set, batch, workers, True, seed, self.dist.rank, self.dist.world_size
        )
        self.validator = None
        if self.main:
            val_set = build_dataset(data, "val", self.imgsz, training=False, stride=stride)
            # Validation images only need a letterbox (~1 ms each): half the workers suffice.
            loader = build_dataloader(val_set, batch * 2, workers // 2, shuffle=False, seed=seed)
            self.validator = Validator(
                loader, data.names, self.device, self.hyp["val_conf"], self.hyp["val_iou"],
                self.hyp["max_det"], self.precision,
            )  # fmt: skip
        reports = {"train": self.train_set.report}
        if self.validator is not None:
            reports["val"] = self.validator.dataloader.dataset.report
        check_training_splits(reports, data.source, verbose=self.main)
        self.accumulate, decay_scale = accumulation(
            batch * self.dist.world_size, int(self.hyp["nbs"]), bool(self.hyp["accumulate"])
        )
        self.optimizer = build_optimizer(
            model, self.hyp["optimizer"], float(self.hyp["lr0"]), float(self.hyp["momentum"]),
            float(self.hyp["weight_decay"]) * decay_scale,
        )  # fmt: skip
        self.schedule = Schedule(self.hyp, len(self.train_loader), self.accumulate)
        self.ema = (
            ModelEMA(model, self.hyp["ema_decay"], self.hyp["ema_tau"]) if self.hyp["ema"] else None
        )
        self.scaler = torch.amp.GradScaler(self.device.type, enabled=self.precision.needs_scaler)
        self.model = dist.wrap(model, self.dist, self.device)
        self.start_epoch, self.best_fitness, self.best_epoch = 0, -1.0, -1
        self.epoch, self.stop, self.best_metrics = 0, False, {}
        if resume is not None:
            self._restore(resume)
        n_params = sum(p.numel() for p in model.parameters())
        source = model_cfg["cfg"]
        source = Path(source).name if isinstance(source, str) else "model mapping"
        n_val = len(self.validator.dataloader.dataset) if self.validator else 0
        self.banner = (
            f"train: {source} scale {model.scale} ({n_params:,} params)"
            f", {len(self.train_set)} train / {n_val} val "
            f"images at {self.imgsz}, batch {batch}x{self.dist.world_size}, "
            f"epochs {self.epochs}, {self.hyp['optimizer']} lr0 {self.hyp['lr0']}, "
            f"device {self.device}, {self.threads or torch.get_num_threads()} threads, "
            f"{workers} workers, {self.precision}, "
            f"{'channels_last' if self.channels_last else 'contiguous'} ({self.format_reason})"
        )
        self.csv: ResultsCSV | None = None  # opened by open_run()

    def open_run(self) -> None:
        """Make :attr:`run_dir` ready to train into (main process; :meth:`fit` calls it): the
        ``weights/`` folder without stale temporary files, ``config.yaml``, ``results.csv``.

        Raises:
            OSError: A folder or file that cannot be written (the message names it).
        """
        prepare_run_dir(self.run_dir, self.cfg)
        self.csv = ResultsCSV(
            self.run_dir / "results.csv", self.loss_names, self.start_epoch, self.mask_count > 0
        )
        print(f"{self.banner} -> {self.run_dir}", flush=True)

    # ------------------------------------------------------------------ state
    def _restore(self, ckpt: dict[str, Any]) -> None:
        unwrap(self.model).load_state_dict(ckpt["state_dict"])
        self.optimizer.load_state_dict(ckpt["optimizer"])
        if self.ema is not None and ckpt.get("ema"):
            self.ema.load_state_dict(ckpt["ema"], ckpt.get("updates", 0))
        if ckpt.get("scaler"):
            self.scaler.load_state_dict(ckpt["scaler"])
        if ckpt.get("rng"):
            set_rng_state(ckpt["rng"])
        self.start_epoch = int(ckpt["epoch"]) + 1
        best = ckpt.get("best_fitness")  # 0.0 is a fitness: only None means "none yet"
        self.best_fitness = -1.0 if best is None else float(best)
        self.best_epoch = int(ckpt.get("best_epoch", -1))
        self.best_metrics = dict(ckpt.get("best_metrics") or {})
        if self.start_epoch >= self.epochs:
            raise ConfigError(nothing_to_resume("the run", self.start_epoch, self.epochs))

    def _payload(self, epoch: int, metrics: dict[str, Any], full: bool) -> dict[str, Any]:
        model = unwrap(self.model)
        return {
            "model_yaml": self.model_yaml,
            "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
            "ema": {k: v.cpu() for k, v in self.ema.state_dict().items()} if self.ema else None,
            "updates": self.ema.updates if self.ema else 0,
            "names": dict(model.names),
            "imgsz": self.imgsz,
            "epoch": epoch,
            "best_fitness": self.best_fitness,
            "best_epoch": self.best_epoch,
            "best_metrics": _scalars(self.best_metrics),
            "metrics": _scalars(metrics),
            "train_cfg": self.cfg,
            "optimizer": self.optimizer.state_dict() if full else None,
            "scaler": self.scaler.state_dict() if full and self.precision.needs_scaler else None,
            "rng": rng_state() if full else None,
        }

    def eval_model(self) -> nn.Module:
        """The model validation measures (the EMA when enabled)."""
        return self.ema.ema if self.ema is not None else unwrap(self.model)

    def _fire(self, event: str) -> None:
        for fn in self.callbacks.get(event, []):
            fn(self)

    # ------------------------------------------------------------------ loop
    def train_epoch(self, epoch: int) -> tuple[np.ndarray, int]:
        """One pass over the training loader; returns (mean loss items, images seen)."""
        self.model.train()
        self.train_set.set_epoch(epoch, self.epochs)
        if hasattr(self.criterion, "set_epoch"):  # epoch-scheduled loss terms (YOLOX's L1)
            self.criterion.set_epoch(epoch, self.epochs)
        nb = len(self.train_loader)
        sums, n_images, last_step = np.zeros(len(self.loss_names)), 0, epoch * nb - 1
        bar = progress(self.train_loader, nb, self.main)
        for i, batch in enumerate(bar):
            self.batch_index = i
            self._fire("on_batch_start")
            ni = i + nb * epoch
            self.schedule.apply(self.optimizer, ni, epoch)
            x = to_model_input(batch["img"], self.device, self.channels_last)
            targets = batch["targets"].to(self.device)
            with self.precision.autocast():
                pred = self.model(x)
            # the loss (and the assigner in it) in fp32, whatever the forward ran in
            loss, items = self.criterion(as_float(pred), targets, **self._mask_targets(batch))
            items = items.detach().float().cpu().numpy()
            if not (math.isfinite(float(loss.detach())) and np.isfinite(items).all()):
                parts = ", ".join(f"{n}={v:.4g}" for n, v in zip(self.loss_names, items))
                raise TrainingError(
                    f"non-finite loss at epoch {epoch + 1}, batch {i + 1}/{nb} ({parts}); "
                    "training stopped, the last good checkpoint is kept. Try a lower lr0, "
                    "train.amp=false, or check the labels"
                )
            self.scaler.scale(loss * self.dist.world_size).backward()
            if ni - last_step >= self.schedule.accumulate_at(ni) or i == nb - 1:
                self.optimizer_step()
                last_step = ni
            sums += items
            n_images += x.shape[0]
            if self.main:
                bar.set_description(
                    describe(epoch, self.epochs, self.loss_names, sums / (i + 1), len(targets)),
                    refresh=False,
                )  # noqa: E501
        return sums / max(nb, 1), n_images

    def _mask_targets(self, batch: dict[str, Any]) -> dict[str, torch.Tensor | None]:
        """The mask keyword arguments of a mask head's criterion (none for a box head)."""
        if not self.mask_count:
            return {}
        amodal = batch.get("amodal_masks")
        return {
            "masks": batch["masks"].to(self.device),
            "amodal_masks": None if amodal is None else amodal.to(self.device),
        }

    def optimizer_step(self) -> None:
        """Unscale, clip to ``clip_grad``, step, zero the gradients, update the EMA."""
        self.scaler.unscale_(self.optimizer)
        if self.hyp["clip_grad"]:
            torch.nn.utils.clip_grad_norm_(self.model.parameters(), float(self.hyp["clip_grad"]))
        self.scaler.step(self.optimizer)
        self.scaler.update()
        self.optimizer.zero_grad(set_to_none=True)
        if self.ema is not None:
            self.ema.update(self.model)

    def fit(self) -> TrainResult:
        """Train from ``start_epoch`` to ``epochs`` (or an early stop); rank 0 saves and logs.

        Torch runs with :attr:`threads` compute threads meanwhile (the count is restored after).
        """
        with torch_threads(self.threads):
            return self._fit()

    def _fit(self) -> TrainResult:
        last = best = None
        if self.main:
            self.open_run()
            weights = self.run_dir / "weights"
            last, best = weights / "last.pt", weights / "best.pt"
        t_start, images, stopped_early, train_time = time.time(), 0, False, 0.0
        epoch = self.start_epoch
        for epoch in range(self.start_epoch, self.epochs):
            self.epoch = epoch
            self._fire("on_epoch_start")
            t_epoch = time.time()
            losses, n = self.train_epoch(epoch)
            train_time += time.time() - t_epoch
            images += n * self.dist.world_size
            if self.dist.enabled:
                dist.sync_buffers(self.model)
            if self.ema is not None and self.dist.enabled:
                dist.sync_buffers(self.ema.ema)
            if self.main:
                stopped_early |= self._end_epoch(epoch, losses, time.time() - t_start, last, best)
            self._fire("on_epoch_end")
            if dist.broadcast_flag(self.stop):
                break
        seconds = time.time() - t_start
        self._fire("on_train_end")
        return TrainResult(
            run_dir=self.run_dir, last=last, best=best if best and best.is_file() else None,
            metrics=self.best_metrics, epochs_run=epoch + 1 - self.start_epoch,
            stopped_early=stopped_early, train_seconds=seconds,
            images_per_second=images / max(train_time, 1e-9),
        )  # fmt: skip

    def _end_epoch(self, epoch: int, losses, seconds: float, last: Path, best: Path) -> bool:
        """Validate, log, save ``last.pt`` (and ``best.pt``); True when patience ran out."""
        model = unwrap(self.model)
        bad = [k for k, v in model.state_dict().items() if v.is_floating_point() and not torch.isfinite(v).all()]  # noqa: E501  # fmt: skip
        if bad:
            raise TrainingError(
                f"non-finite weights after epoch {epoch + 1} ({bad[0]}); training stopped, "
                "the last good checkpoint is kept"
            )
        metrics: dict[str, Any] = {}
        if epoch == self.epochs - 1 or (epoch + 1) % int(self.hyp["val_every"]) == 0:
            metrics = self.validator.run(self.eval_model())
            print(f"epoch {epoch + 1}/{self.epochs}  {metrics_line(metrics)}", flush=True)
        improved = bool(metrics) and metrics["fitness"] > self.best_fitness
        if improved:
            self.best_fitness, self.best_epoch = metrics["fitness"], epoch
            self.best_metrics = dict(metrics)
        lr = next(g["lr"] for g in self.optimizer.param_groups if g["name"] == "weight")
        size = self._log(epoch, losses, lr, metrics, seconds)
        # best.pt first: if last.pt then fails, resuming the older last.pt redoes this epoch and
        # rewrites the same best.pt (the other order leaves a last.pt trusting an unwritten best)
        saves = [(best, False)] if improved else []
        for path, full in [*saves, (last, True)]:
            try:
                save_checkpoint(path, self._payload(epoch, metrics, full=full))
            except OSError as err:
                self.csv.truncate(size)  # the epoch did not happen as far as resume knows
                raise write_error(path, err) from None
        patience = int(self.hyp["patience"])
        if patience and self.best_epoch >= 0 and epoch - self.best_epoch >= patience:
            print(f"early stop: no improvement for {patience} epochs", flush=True)
            self.stop = True
            return True
        return False

    def _log(self, epoch: int, losses, lr: float, metrics: dict, seconds: float) -> int:
        """Append the epoch's results.csv row; returns the file size before it."""
        row: dict[str, Any] = {"epoch": epoch + 1, "lr": float(lr), "time": round(seconds, 1)}
        row.update({f"train/{n}": float(v) for n, v in zip(self.loss_names, losses)})
        columns = metric_columns(self.mask_count > 0)
        row.update({c: float(metrics[k]) for c, k in columns.items() if k in metrics})
        return self.csv.append(row)


def _scalars(metrics: Mapping[str, Any]) -> dict[str, float]:
    """The float entries of a metrics dict (what a weights-only checkpoint may hold)."""
    return {k: float(v) for k, v in metrics.items() if isinstance(v, (int, float, np.floating))}


def train(
    config: str | Path | Mapping[str, Any] | None = None,
    overrides: Iterable[Override] = (),
    *,
    resume: str | Path | None = None,
    callbacks: Mapping[str, Iterable[Callback]] | None = None,
) -> TrainResult:
    """Train an experiment (or continue one) and return where it went and how it did.

    Args:
        config: Experiment YAML, model YAML, mapping, or ``None`` for the defaults.
        overrides: ``key=value`` strings (``epochs=5``, ``train.batch=8``, ``scale=s``, ...) or
            typed ``(key, value)`` pairs. With ``resume`` only
            :data:`~fruitnet.engine.experiment.RESUMABLE` keys (``epochs``: the new total).
        resume: A ``last.pt`` to continue from (its saved config is used; ``config`` ignored).
        callbacks: See :class:`Trainer`.

    Returns:
        A :class:`TrainResult` (run folder, checkpoints, best metrics, speed).

    Raises:
        ConfigError, DataConfigError, CheckpointError: Bad inputs (one-line messages), raised
            before the run folder is created or touched.
        OSError: A run folder or file that cannot be written (the message names it).
        TrainingError: A non-finite loss (the last good ``last.pt`` is kept).
    """
    ckpt, run_dir = None, None
    if resume is not None:
        ckpt, cfg, run_dir = resume_state(resume, overrides)
    else:
        cfg = load_experiment(config, overrides)
        cfg["data"] = str(resolve_data(cfg.get("data")))
    info = dist.from_env()
    if info.is_main and run_dir is None:
        check_project(cfg["train"]["project"])  # fail fast, before the data is scanned
    created = False
    try:
        trainer = Trainer(cfg, None, callbacks, ckpt)  # all checks; writes nothing
        if info.is_main:
            if run_dir is None:
                hyp = cfg["train"]
                run_dir, created = new_run_dir(hyp["project"], hyp["name"], bool(hyp["exist_ok"]))
                cfg["train"]["name"] = run_dir.name
            trainer.run_dir = run_dir
        result = trainer.fit()
        if info.is_main and cfg["train"]["plots"]:
            try:
                with torch_threads(trainer.threads):
                    final_plots(result.run_dir, result.best or result.last, trainer.validator,
                                trainer.device)  # fmt: skip
            except OSError as err:  # the run itself is complete: say so rather than fail it
                print(f"warning: plots not written ({err}); the weights are in "
                      f"{result.run_dir / 'weights'}", file=sys.stderr)  # fmt: skip
    except BaseException:
        if created:  # a new folder with no checkpoint in it is of no use to anyone
            remove_unfinished_run(run_dir)
        raise
    finally:
        dist.cleanup()
    return result

"""Training: Adam, exponential learning-rate decay per epoch, validation every epoch, exact resume.

A run folder holds::

    RUN/config.json            model and training configs, dataset path
    RUN/checkpoints/last.pt    model, optimizer, scheduler, RNG states, epoch, log: resume continues exactly
    RUN/best.pt                model weights and config at the lowest validation loss
    RUN/log.csv                one row per epoch: losses, learning rate, seconds
    RUN/tensorboard/           the same as TensorBoard scalars (if tensorboard is installed)

Channels-last memory format; on CUDA also bf16 autocast and optionally ``torch.compile``. Under torchrun
(or any initialised process group) the model is wrapped in DDP with synchronised batch norm, each
process trains on its share of every batch (``batch_size / world`` frames) and only rank 0 writes::

    torchrun --nproc_per_node 2 -m avh train DATASET --out RUN --preset paper
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import functools
import io
import math
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import torch
from torch import nn
from torch.utils.data import BatchSampler, DataLoader, DistributedSampler

from avh import checks
from avh.body import load_body
from avh.body.base import BodyModel
from avh.dataset.index import INDEX, read_index
from avh.errors import AvhError, OptionError
from avh.model.data import (
    Frames,
    MapsDataset,
    average_maps,
    check_finite,
    downsample,
    open_dataset,
    open_frames,
)
from avh.model.distributed import on_main_first, resolve_device, setup, synchronise_batch_norm, teardown
from avh.model.frames import Skinning, skinning_image, texel_frames
from avh.model.locality import pose_mask
from avh.model.losses import avh_loss
from avh.model.mirror import Mirror, MirroredFrames, body_mirror, with_mirrored
from avh.model.network import AVHNet, ModelConfig
from avh.resume import files_digest, open_stage
from avh.storage import atomic_path, existing_file, read_json, write_json

LOG_FIELDS = (
    "epoch",
    "loss",
    "texture",
    "displacement",
    "val_loss",
    "val_texture",
    "val_displacement",
    "lr",
    "seconds",
)


@dataclass
class TrainConfig:
    """Optimisation (defaults: the paper's values)."""

    epochs: int = 500
    batch_size: int = 8
    """Frames per optimiser step, over all processes together."""
    lr: float = 0.00131
    gamma: float = 0.99
    """Learning-rate decay per epoch."""
    beta1: float = 0.9
    beta2: float = 0.999
    seed: int = 0
    device: str = "auto"
    """'auto' (CUDA if available), 'cpu', 'cuda' or 'cuda:N'."""
    mixed_precision: bool = True
    """bf16 autocast (CUDA only)."""
    channels_last: bool = True
    """Channels-last memory format (on CPU too: ~20% faster steps at the cpu preset's size)."""
    compile: bool = False
    """torch.compile the model (CUDA only)."""
    checkpoint_every: int = 5
    """Epochs between resume checkpoints (the last epoch always writes one); a killed run repeats at most
    this many epochs, exactly."""
    num_workers: int = 0
    """DataLoader workers, for datasets other than the in-memory MapsDataset."""
    progress: bool = True
    tensorboard: bool = True
    mirror: bool = False
    """Also train on the training frames mirrored left–right, their change from the mean maps carried to
    the other side (:mod:`avh.model.mirror`; beyond the paper): bends that the capture shows on one side
    only are learned on both. A frame whose mirrored pose is close to a training pose is not mirrored.
    Needs the body model the dataset names."""

    def __post_init__(self) -> None:
        checks.finite(self)
        checks.at_least(self, 1, "epochs", "batch_size", "checkpoint_every")
        checks.at_least(self, 0, "seed", "num_workers")
        checks.positive(self, "lr")
        checks.within(self, 0, 1, "gamma", "beta1", "beta2")
        checks.positive(self, "gamma")
        for name in ("beta1", "beta2"):
            if getattr(self, name) >= 1:
                raise OptionError(name, f"must be below 1, got {getattr(self, name)}")
        checks.device(self)


RESUMABLE = ("epochs", "device", "compile", "progress", "tensorboard", "num_workers", "checkpoint_every")
"""Training settings that a resumed run may change: they do not change what an epoch computes."""
OWNED = ("config.json", "checkpoints", "best.pt", "log.csv", "tensorboard", "metrics.json")
"""What a training run writes into its folder (``--force`` removes it, and the evaluation of it)."""


def train_settings(model: ModelConfig, config: TrainConfig, dataset: str | None) -> dict[str, Any]:
    """What a run's results depend on: the dataset (its index's digest), the model, and the training
    settings that a resumed run may not change. The model's root displacement frame (the default) is
    left out, so that a run trained before that setting existed still resumes."""
    index = None if dataset is None else files_digest([Path(dataset) / INDEX])
    train = {k: v for k, v in dataclasses.asdict(config).items() if k not in RESUMABLE}
    network = dataclasses.asdict(model)
    if network["displacement_frame"] == "root":
        del network["displacement_frame"]
    return {"dataset": dataset, "dataset_index": index, "model": network, "train": train}


@dataclass
class Runtime:
    """What the device allows of the config: only CUDA gets autocast and compile."""

    device: torch.device
    autocast: bool
    channels_last: bool
    compile: bool


def runtime(config: TrainConfig, device: torch.device) -> Runtime:
    cuda = device.type == "cuda"
    return Runtime(device, cuda and config.mixed_precision, config.channels_last, cuda and config.compile)


@dataclass
class TrainResult:
    epochs: int
    final_val_loss: float
    best_val_loss: float
    best_epoch: int
    seconds: float
    """Training time summed over every session of the run (resumes included)."""
    mirrored: int = 0
    """Mirrored frames trained on besides the training frames (``config.mirror``)."""


@dataclass
class TrainStageConfig:
    """Settings of ``avh train``."""

    dataset: Path
    """The dataset folder (dataset.json + frames/)."""
    out: Path
    """The run folder."""
    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    resume: bool = False
    """Continue the run in ``out`` exactly where it stopped (its last checkpoint)."""
    force: bool = False
    """Start over: remove the run in ``out`` (checkpoints, best model, logs, evaluation) first."""
    in_memory: bool = True
    """Hold every frame in memory (24 MiB a frame at 1024²), else read frames from disk as batches need
    them."""

    def __post_init__(self) -> None:
        if self.resume and self.force:
            raise OptionError("resume", "continues a run, --force starts it over: give one of them")


@dataclass
class _Session:
    """A training run being trained: the model (and the network that runs it: DDP, compiled), the
    optimiser and its schedule, and the state a checkpoint keeps."""

    model: nn.Module
    network: nn.Module
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LRScheduler
    state: dict[str, Any]


def _open_session(
    train_data: Frames,
    model_config: ModelConfig,
    config: TrainConfig,
    proc: Any,
    rt: Runtime,
    last: Path | None,
    pose_mask: torch.Tensor | None,
    skinning: Skinning | None,
) -> _Session:
    """The model, its optimiser and schedule, started afresh or (``last``: a checkpoint) resumed;
    ``pose_mask``: a ``pose="local"`` network's (:meth:`AVHNet.set_pose_mask`); ``skinning``: a
    ``displacement_frame="skinned"`` network's (:meth:`AVHNet.set_skinning`), whose mean displacement is
    then taken in the texels' skinned frames."""
    if proc.device.type == "cuda":
        torch.backends.cudnn.benchmark = True  # fixed shapes: pick the fastest convolution algorithms once
    torch.manual_seed(config.seed)
    net = AVHNet.from_config(model_config).to(proc.device)
    frames = None
    if model_config.displacement_frame == "skinned":
        if skinning is None:
            raise AvhError(
                "a network with skinned displacement frames needs the skinning (from the body model)"
            )
        net.set_skinning(*(t.to(proc.device) for t in skinning))
        frames = functools.partial(texel_frames, weights=skinning[0], parents=skinning[1].tolist())
    if model_config.base == "mean":
        net.set_base(*(maps.to(proc.device) for maps in average_maps(train_data, frames)))
    if model_config.pose == "local":
        if pose_mask is None:
            raise AvhError("a network with local pose conditioning needs its pose mask (from the body model)")
        net.set_pose_mask(pose_mask.to(proc.device))
    model: nn.Module = net
    if proc.world > 1:  # before the optimizer: the synchronised layers have new parameter objects
        model = synchronise_batch_norm(model, proc.device)
    if rt.channels_last:
        to: Any = model.to  # torch's stubs do not know memory_format
        model = to(memory_format=torch.channels_last)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr, betas=(config.beta1, config.beta2))
    scheduler = torch.optim.lr_scheduler.ExponentialLR(optimizer, gamma=config.gamma)
    state: dict[str, Any] = {"epoch": 0, "best_val": math.inf, "best_epoch": -1, "seconds": 0.0, "log": []}
    if last is not None:
        ckpt = load_checkpoint(last, proc.device)
        model.load_state_dict(ckpt["model"])
        optimizer.load_state_dict(ckpt["optimizer"])
        scheduler.load_state_dict(ckpt["scheduler"])
        _set_rng(ckpt["rng"])
        state = {k: ckpt[k] for k in state}
    network: nn.Module = model
    if proc.world > 1:
        ids = [proc.device.index] if proc.device.type == "cuda" else None
        network = nn.parallel.DistributedDataParallel(model, device_ids=ids)
    if rt.compile:
        network = cast(nn.Module, torch.compile(network))
    return _Session(model, network, optimizer, scheduler, state)


def _train_epoch(
    session: _Session, fetch, steps: int, rt: Runtime, proc: Any, epoch: int, bar
) -> torch.Tensor:
    """One pass over the training batches; the summed (total, texture, displacement) losses."""
    session.network.train()
    sums = torch.zeros(3, device=proc.device)
    for step, batch in enumerate(fetch()):
        with torch.autocast(proc.device.type, torch.bfloat16, enabled=rt.autocast):
            texture, displacement = session.network(batch["pose"])
        losses = avh_loss(texture, displacement, batch)
        session.optimizer.zero_grad(set_to_none=True)
        losses["total"].backward()
        session.optimizer.step()
        sums += torch.stack([losses[k].detach() for k in ("total", "texture", "displacement")]) * len(
            batch["pose"]
        )
        if bar and (step % 10 == 0 or step == steps - 1):  # .item() waits for the GPU
            bar.step(epoch, step, losses["total"].item())
    if proc.world > 1:
        torch.distributed.all_reduce(sums)
    return sums


def train(
    train_data: Frames,
    val_data: Frames,
    model_config: ModelConfig,
    config: TrainConfig,
    out: str | os.PathLike,
    resume: bool = False,
    dataset_path: str | None = None,
    force: bool = False,
    pose_mask: torch.Tensor | None = None,
    mirror: Mirror | None = None,
    skinning: Skinning | None = None,
) -> TrainResult:
    """Train an :class:`AVHNet` on ``train_data``, validating on ``val_data`` every epoch, into ``out``:
    afresh (a folder holding a run with other settings is refused unless ``force``: it starts over), or,
    with ``resume``, from the run's last checkpoint. Training stops at an epoch whose loss is not
    finite. ``pose_mask``: which joints each cuboid cell sees, for ``pose="local"``
    (:func:`avh.model.locality.pose_mask`); ``mirror``: the body's, for ``config.mirror``
    (:func:`avh.model.mirror.body_mirror`); ``skinning``: the body's texels' skinning weights and its
    joints' parents, for ``displacement_frame="skinned"`` (:func:`dataset_skinning`)."""
    out = Path(out)
    proc = setup(config.device)
    if config.batch_size % proc.world:
        raise AvhError(f"batch size {config.batch_size} is not divisible by the {proc.world} processes")
    for name, data in (("training", train_data), ("validation", val_data)):
        check_finite(data, name)
    if config.mirror and mirror is None:
        raise AvhError("training on mirrored frames (--mirror) needs the body's mirror")
    settings = train_settings(model_config, config, dataset_path)
    with contextlib.ExitStack() as stack:
        stack.callback(teardown, proc)
        on_main_first(proc, lambda: stack.enter_context(open_stage(out, "train", settings, force, OWNED)))
        last_path = out / "checkpoints" / "last.pt"
        if resume and not has_checkpoint(out):
            raise AvhError(
                f"{out}: --resume, but the run has no checkpoint ({last_path}); train without --resume"
            )
        if has_checkpoint(out) and not resume:
            raise AvhError(f"{out}: already holds a training run; --resume continues it, --force starts over")
        if proc.main:
            record = {"model": dataclasses.asdict(model_config), "train": dataclasses.asdict(config)}
            write_json(out / "config.json", record | {"dataset": dataset_path})
        last = last_path if resume else None
        return _train(
            train_data, val_data, model_config, config, out, proc, last, stack, pose_mask, mirror, skinning
        )


def _train(
    train_data: Frames,
    val_data: Frames,
    model_config: ModelConfig,
    config: TrainConfig,
    out: Path,
    proc: Any,
    last_path: Path | None,
    stack: contextlib.ExitStack,
    pose_mask: torch.Tensor | None,
    mirror: Mirror | None,
    skinning: Skinning | None,
) -> TrainResult:
    """The epochs of :func:`train` (``last_path``: the checkpoint to resume from); ``stack`` closes what
    they open. The network's base maps are those of the training frames themselves, not mirrored."""
    rt = runtime(config, proc.device)
    last = out / "checkpoints" / "last.pt"
    session = _open_session(train_data, model_config, config, proc, rt, last_path, pose_mask, skinning)
    state = session.state
    frames = with_mirrored(train_data, mirror) if config.mirror and mirror is not None else train_data
    n_train, n_val = len(frames), len(val_data)
    sampler: DistributedSampler[int] = DistributedSampler(
        frames, num_replicas=proc.world, rank=proc.rank, shuffle=True, seed=config.seed
    )
    batches = BatchSampler(sampler, config.batch_size // proc.world, drop_last=False)
    fetch_train = _fetcher(frames, batches, proc.device, config.num_workers)
    val_batches = list(BatchSampler(range(n_val), config.batch_size, drop_last=False))
    fetch_val = _fetcher(val_data, val_batches, proc.device, config.num_workers)

    writer = _tensorboard(out / "tensorboard", state["epoch"]) if proc.main and config.tensorboard else None
    bar = _progress(config.epochs, len(batches), state["epoch"]) if proc.main and config.progress else None
    if writer:
        stack.callback(writer.close)
    if bar:
        stack.enter_context(bar)
    for epoch in range(state["epoch"], config.epochs):
        start = time.perf_counter()
        sampler.set_epoch(epoch)
        sums = _train_epoch(session, fetch_train, len(batches), rt, proc, epoch, bar)
        train_losses = (sums / n_train).tolist()
        lr = session.scheduler.get_last_lr()[0]
        session.scheduler.step()
        val = evaluate_loss(session.network, fetch_val, n_val, rt)
        if not all(math.isfinite(x) for x in train_losses + val):
            raise AvhError(
                f"{out}: the loss is not finite in epoch {epoch + 1} (training {train_losses[0]:.3g}, "
                f"validation {val[0]:.3g}); stopped, the run is kept as of epoch {state['epoch']} (try a "
                "lower --lr)"
            )
        state["seconds"] += time.perf_counter() - start
        state["epoch"] = epoch + 1
        row = dict(zip(LOG_FIELDS, [epoch, *train_losses, *val, lr, state["seconds"]], strict=True))
        state["log"].append(row)
        improved = val[0] < state["best_val"]
        if improved:
            state["best_val"], state["best_epoch"] = val[0], epoch
        if proc.main:
            if improved:
                save_model(out / "best.pt", session.model, model_config, epoch=epoch, val_loss=val[0])
            if state["epoch"] % config.checkpoint_every == 0 or state["epoch"] == config.epochs:
                _save_checkpoint(last, session.model, session.optimizer, session.scheduler, state)
            _write_log(out / "log.csv", state["log"])
            if writer:
                for key in LOG_FIELDS[1:-1]:
                    writer.add_scalar(key, row[key], epoch)
                writer.flush()
            if bar:
                bar.epoch_done(epoch, train_losses[0], val[0])
    final = state["log"][-1]["val_loss"] if state["log"] else math.nan
    best, mirrored = state["best_val"], n_train - len(train_data)
    return TrainResult(state["epoch"], final, best, state["best_epoch"], state["seconds"], mirrored)


def run(config: TrainStageConfig) -> TrainResult:
    """The ``train`` stage: train on a dataset folder (:func:`avh.model.data.open_dataset`), its maps reduced
    to the model's resolution; the number of joints comes from the dataset."""
    train_data: Frames
    val_data: Frames
    if (Path(config.out) / INDEX).exists():
        raise AvhError(f"{config.out}: is a dataset folder; write the run elsewhere")
    model_config = config.model
    model_config.check_sizes()
    resolve_device(config.train.device)  # before the data: a device that is not there fails at once
    stored = read_index(config.dataset).resolution
    if stored % model_config.resolution:
        raise AvhError(
            f"{Path(config.dataset) / INDEX}: its maps are {stored}², which a {model_config.resolution}² "
            f"model cannot be trained on (--resolution must divide {stored})"
        )
    if config.in_memory:
        splits = open_dataset(config.dataset)
        train_data, val_data = (downsample(d, model_config.resolution) for d in (splits.train, splits.val))
    else:
        train_data, val_data = open_frames(config.dataset, model_config.resolution)
        for data in (train_data, val_data):
            data.check()
    model_config = dataclasses.replace(model_config, n_joints=train_data.n_joints)
    mask = dataset_pose_mask(config.dataset, model_config) if model_config.pose == "local" else None
    mirror = dataset_mirror(config.dataset, model_config) if config.train.mirror else None
    skinning = (
        dataset_skinning(config.dataset, model_config)
        if model_config.displacement_frame == "skinned"
        else None
    )
    dataset = str(Path(config.dataset).resolve())
    out, resume, force = config.out, config.resume, config.force
    return train(
        train_data, val_data, model_config, config.train, out, resume, dataset, force, mask, mirror, skinning
    )


def dataset_body(dataset: str | os.PathLike, model_config: ModelConfig, needs: str) -> BodyModel:
    """The body model that ``dataset``'s index names, which ``needs`` (what asks, for the error)."""
    path = Path(dataset) / INDEX
    index = read_index(dataset)
    if index.body_model is None:
        raise AvhError(f"{path}: names no body model, which {needs} needs")
    body = load_body(index.body_model)
    if len(body.pose_joints) != model_config.n_joints:
        raise AvhError(
            f"{path}: {model_config.n_joints} joints per pose, the {body.name} body {len(body.pose_joints)}"
        )
    return body


def dataset_pose_mask(dataset: str | os.PathLike, model_config: ModelConfig) -> torch.Tensor:
    """The pose mask of a ``pose="local"`` network on ``dataset``, from the body model its index names."""
    body = dataset_body(dataset, model_config, "local pose conditioning (--pose local)")
    return torch.from_numpy(pose_mask(body, model_config.fc, model_config.pose_rings))


def dataset_skinning(dataset: str | os.PathLike, model_config: ModelConfig) -> Skinning:
    """The texels' skinning weights (J, R, R) at the model's resolution and the joints' parents (J,) of
    a ``displacement_frame="skinned"`` network on ``dataset``, from the body model its index names."""
    body = dataset_body(dataset, model_config, "skinned displacement frames (--displacement-frame skinned)")
    weights = torch.from_numpy(skinning_image(body, model_config.resolution))
    return weights, torch.as_tensor(body.joint_parents, dtype=torch.int64)


def dataset_mirror(dataset: str | os.PathLike, model_config: ModelConfig) -> Mirror:
    """The mirror (:func:`~avh.model.mirror.body_mirror`) of the body that ``dataset``'s displacements
    are offsets from, at the model's resolution."""
    body = dataset_body(dataset, model_config, "training on mirrored frames (--mirror)")
    shape = read_index(dataset).shape
    return body_mirror(body, body.default_shape() if shape is None else shape, model_config.resolution)


def run_dataset(run: str | os.PathLike) -> Path:
    """The dataset folder that the run folder ``run`` was trained on (its ``config.json`` says)."""
    path = Path(run) / "config.json"
    record = read_json(path)
    dataset = record.get("dataset") if isinstance(record, dict) else None
    if not isinstance(dataset, str) or not dataset:
        raise AvhError(f"{path}: names no dataset")
    return Path(dataset)


def has_checkpoint(run: str | os.PathLike) -> bool:
    """Whether the run folder ``run`` holds a checkpoint to resume from."""
    return (Path(run) / "checkpoints" / "last.pt").is_file()


def run_configs(run: str | os.PathLike, **overrides: Any) -> tuple[ModelConfig, TrainConfig]:
    """The configs a run was started with (``run/config.json``), updated by ``overrides`` (field →
    value; ``None`` values ignored) of either."""
    path = Path(run) / "config.json"
    record = read_json(path)
    try:
        model, train = dict(record["model"]), dict(record["train"])
        for key, value in overrides.items():
            if value is not None:
                (model if key in model else train)[key] = value
        return ModelConfig(**model), TrainConfig(**train)
    except (KeyError, TypeError, ValueError) as exc:
        raise AvhError(f"{path}: not a run's configs ({type(exc).__name__}: {exc})") from None


def evaluate_loss(network: nn.Module, fetch, n: int, rt: Runtime) -> list[float]:
    """Mean over ``n`` frames of (total, texture, displacement) loss, in eval mode."""
    network.eval()
    sums = torch.zeros(3, device=rt.device)
    with torch.no_grad(), torch.autocast(rt.device.type, torch.bfloat16, enabled=rt.autocast):
        for batch in fetch():
            texture, displacement = network(batch["pose"])
            losses = avh_loss(texture, displacement, batch)
            sums += torch.stack([losses[k].float() for k in ("total", "texture", "displacement")]) * len(
                batch["pose"]
            )
    return (sums / n).tolist()


def _fetcher(data: Frames | MirroredFrames, batches, device: torch.device, num_workers: int):
    """A callable that yields the batches of ``batches`` (index lists) as dicts of tensors on ``device``."""
    if isinstance(data, MapsDataset):
        on_device = data.to(device)

        def fetch_maps() -> Iterator[dict[str, torch.Tensor]]:
            for indices in batches:
                yield on_device.batch(indices)

        return fetch_maps
    loader = DataLoader(
        data, batch_sampler=batches, num_workers=num_workers, pin_memory=device.type == "cuda"
    )

    def fetch_loader() -> Iterator[dict[str, torch.Tensor]]:
        for batch in loader:
            yield {k: v.to(device, non_blocking=True) for k, v in batch.items()}

    return fetch_loader


def save_model(path: Path, model: nn.Module, model_config: ModelConfig, **extra: Any) -> None:
    """Write the weights and config of ``model`` (no optimizer state), atomically."""
    _save(path, {"model": _cpu_state(model), "model_config": dataclasses.asdict(model_config), **extra})


def load_model(path: str | os.PathLike, device: str | torch.device = "cpu") -> AVHNet:
    """An :class:`AVHNet` in eval mode from a file written by :func:`save_model`."""
    ckpt = load_checkpoint(Path(path), torch.device(device))
    try:
        model = AVHNet.from_config(ModelConfig(**ckpt["model_config"]))
        model.load_state_dict(ckpt["model"])
    except (KeyError, TypeError, RuntimeError, AvhError) as exc:
        raise AvhError(f"{path}: not an avh model checkpoint ({type(exc).__name__}: {exc})") from None
    return model.to(device).eval()


def load_checkpoint(path: Path, device: torch.device) -> dict[str, Any]:
    """``torch.load`` with ``weights_only=True``: tensors and plain containers only, never code."""
    existing_file(path)
    try:
        return torch.load(path, map_location=device, weights_only=True)
    except Exception as exc:  # torch raises many types for a corrupt or foreign file
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        raise AvhError(f"{path}: not a readable checkpoint ({type(exc).__name__}: {first[:160]})") from None


def _cpu_state(model: nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().cpu() for k, v in model.state_dict().items()}


def _save(path: Path, data: dict[str, Any]) -> None:
    buffer = io.BytesIO()
    torch.save(data, buffer)
    with atomic_path(path) as tmp:
        tmp.write_bytes(buffer.getvalue())


def _save_checkpoint(path: Path, model: nn.Module, optimizer, scheduler, state: dict[str, Any]) -> None:
    _save(
        path,
        {
            "model": _cpu_state(model),
            "optimizer": optimizer.state_dict(),
            "scheduler": scheduler.state_dict(),
            "rng": _get_rng(),
            **state,
        },
    )


def _get_rng() -> dict[str, Any]:
    rng: dict[str, Any] = {"torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        rng["cuda"] = torch.cuda.get_rng_state_all()
    return rng


def _set_rng(rng: dict[str, Any]) -> None:
    torch.set_rng_state(rng["torch"].cpu())
    if "cuda" in rng and torch.cuda.is_available():
        torch.cuda.set_rng_state_all([s.cpu() for s in rng["cuda"]])


def read_log(path: str | os.PathLike) -> list[dict[str, float]]:
    """The rows of a run's ``log.csv`` (:data:`LOG_FIELDS`, as numbers); a file that is not such a log
    raises :class:`AvhError` naming it."""
    try:
        with open(path, newline="") as f:
            rows = [{key: float(row[key]) for key in LOG_FIELDS} for row in csv.DictReader(f)]
    except (KeyError, TypeError, ValueError, csv.Error) as exc:
        raise AvhError(f"{path}: not a training log ({type(exc).__name__}: {exc})") from None
    if not rows:
        raise AvhError(f"{path}: no epoch logged")
    return rows


def _write_log(path: Path, rows: list[dict[str, Any]]) -> None:
    with atomic_path(path) as tmp, tmp.open("w", newline="") as f:
        writer = csv.DictWriter(f, LOG_FIELDS)
        writer.writeheader()
        writer.writerows(rows)


def _tensorboard(log_dir: Path, start_epoch: int):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        return None
    return SummaryWriter(str(log_dir), purge_step=start_epoch)


class _PlainProgress(contextlib.AbstractContextManager):
    """One line per epoch with the losses and the estimated time left."""

    def __init__(self, epochs: int, steps: int, start: int) -> None:
        self.epochs, self.start, self.t0 = epochs, start, time.perf_counter()

    def __exit__(self, *exc: object) -> None:
        return None

    def step(self, epoch: int, step: int, loss: float) -> None:
        return None

    def epoch_done(self, epoch: int, loss: float, val: float) -> None:
        done = epoch + 1 - self.start
        eta = (time.perf_counter() - self.t0) / done * (self.epochs - epoch - 1)
        print(f"epoch {epoch + 1}/{self.epochs}  loss {loss:.3e}  val {val:.3e}  ETA {eta:.0f} s", flush=True)


def _progress(epochs: int, steps: int, start: int):
    try:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
    except ImportError:
        return _PlainProgress(epochs, steps, start)

    class _RichProgress(contextlib.AbstractContextManager):
        def __init__(self) -> None:
            self.bar = Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("loss {task.fields[loss]}  val {task.fields[val]}"),
                TimeRemainingColumn(),
            )
            self.task = self.bar.add_task(
                "train", total=epochs * steps, completed=start * steps, loss="-", val="-"
            )
            self.steps = steps

        def __enter__(self) -> _RichProgress:
            self.bar.start()
            return self

        def __exit__(self, *exc: object) -> None:
            self.bar.stop()

        def step(self, epoch: int, step: int, loss: float) -> None:
            self.bar.update(
                self.task,
                completed=epoch * self.steps + step + 1,
                loss=f"{loss:.3e}",
                description=f"epoch {epoch + 1}/{epochs}",
            )

        def epoch_done(self, epoch: int, loss: float, val: float) -> None:
            self.bar.update(self.task, val=f"{val:.3e}")

    return _RichProgress()

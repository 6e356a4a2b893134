"""The training loop: Adam with the paper's decay, geometric augmentation, per-epoch
held-out accuracy, CSV log, checkpoints and resume, CUDA and DDP (torchrun).
"""

from __future__ import annotations

import csv
import math
import os
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist

from . import losses as L
from .augment import colour_jitter, lr_factor, onecycle_factor, roll_batch
from .config import TrainConfig
from .data import build_cache, holdout_mask, load_cache
from .model import build_model

#: ImageNet normalisation (torchvision's), written into the network contract.
MEAN = (0.485, 0.456, 0.406)
STD = (0.229, 0.224, 0.225)

LOG_FIELDS = [
    "epoch", "step", "lr", "train_loss", "holdout_loss", "holdout_pct_within_0_5m",
    "holdout_pct_within_1m", "holdout_label_accuracy", "holdout_median_position_m",
    "holdout_median_rotation_deg", "elapsed_s", "images_per_s",
]


def seed_everything(seed: int) -> None:
    """Seeds Python's, numpy's and torch's global generators."""
    import random  # noqa: PLC0415

    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def select_device(name: str) -> torch.device:
    """``auto``: CUDA when present (the local rank's GPU under torchrun), else CPU."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda":
        if not torch.cuda.is_available():
            raise RuntimeError("--device cuda but no CUDA device is visible: use --device cpu or auto")
        return torch.device("cuda", int(os.environ.get("LOCAL_RANK", 0)))
    return torch.device("cpu")


class Data:
    """The cache as tensors, split into training and held-out frames."""

    def __init__(self, cache: dict[str, np.ndarray], holdout_every: int):
        n = len(cache["rgb"])
        idx = np.arange(n)
        held = holdout_mask(n, holdout_every)
        self.train_idx = idx[~held]
        self.holdout_idx = idx[held]
        self.rgb = torch.from_numpy(cache["rgb"])
        labels = cache["labels"].astype(np.int64)
        # Void and masked pixels (-1 in the cache) carry no loss: the cross entropy's ignore index.
        labels[labels < 0] = L.IGNORE
        self.labels = torch.from_numpy(labels)
        self.scene = torch.from_numpy(cache["scene"].astype(np.float32))
        self.local = torch.from_numpy(cache["local"].astype(np.float32))
        self.rotation = torch.from_numpy(cache["rotation"].astype(np.float32))
        self.translation = torch.from_numpy(cache["translation"].astype(np.float32))
        self.bearings = torch.from_numpy(cache["bearings"].astype(np.float32))
        self.num_labels = int(cache["num_labels"])
        counted = self.labels[self.train_idx].flatten()
        self.label_counts = torch.bincount(counted[counted >= 0], minlength=self.num_labels)
        self.is_instance = torch.from_numpy(cache["is_instance"].astype(bool))
        lab2inst = np.full(self.num_labels, -1, np.int64)
        lab2inst[cache["instance_labels"]] = np.arange(len(cache["instance_labels"]))
        self.label_to_instance = torch.from_numpy(lab2inst)
        self.instance_mean = torch.from_numpy(cache["instance_mean"].astype(np.float32))
        self.instance_unwhitening = torch.from_numpy(cache["instance_unwhitening"].astype(np.float32))
        self.instance_whitening = torch.from_numpy(cache["instance_whitening"].astype(np.float32))
        tr = self.scene[self.train_idx]
        finite = tr[torch.isfinite(tr).all(dim=-1)]
        if len(finite) == 0:
            raise ValueError("the training frames have no scene coordinates (all sky?)")
        self.coord_mean = finite.mean(dim=0)
        self.coord_scale = finite.std(dim=0).clamp(min=1e-3)
        centres = -torch.einsum("nji,nj->ni", self.rotation, self.translation)
        self.centre_mean = centres[self.train_idx].mean(dim=0)
        self.centre_scale = centres[self.train_idx].std(dim=0).clamp(min=1e-3)

    def normalisation(self) -> dict[str, torch.Tensor]:
        """The training data's coordinate and camera-centre normalisation (saved in checkpoints)."""
        return {k: getattr(self, k).clone() for k in ("coord_mean", "coord_scale", "centre_mean", "centre_scale")}

    def set_normalisation(self, values: dict[str, torch.Tensor]) -> None:
        """Uses a training run's normalisation (to evaluate its network on other frames)."""
        for k, v in values.items():
            setattr(self, k, v)

    def batch(self, ids: torch.Tensor) -> dict[str, torch.Tensor]:
        """Frames ``ids`` as float tensors (image ``[N, 3, H, W]`` in 0..1)."""
        return {
            "image": self.rgb[ids].permute(0, 3, 1, 2).float() / 255.0,
            "labels": self.labels[ids],
            "scene": self.scene[ids],
            "local": self.local[ids],
            "rotation": self.rotation[ids],
            "translation": self.translation[ids],
        }


def normalise(image: torch.Tensor) -> torch.Tensor:
    """``(v - mean) / std`` per plane, as the contract tells gucr to do."""
    mean = torch.tensor(MEAN, device=image.device).view(1, 3, 1, 1)
    std = torch.tensor(STD, device=image.device).view(1, 3, 1, 1)
    return (image - mean) / std


def compute_loss(config: TrainConfig, output, batch: dict[str, torch.Tensor], data: Data, bearings: torch.Tensor, progress: float = 1.0):
    """The configured loss of one batch (tensors already on the device).

    ``progress`` (0..1 through the training) picks PoseNet's direct loss during
    its warm-up; evaluation uses the final loss (``progress = 1``).
    """
    nl = data.num_labels
    weights = L.balanced_class_weights(data.label_counts, config.class_balance)
    if weights is not None and not isinstance(output, tuple):
        weights = weights.to(output.device)
    labels = batch["labels"]
    if config.loss == "posenet":
        pos, quat = output
        scale = data.centre_scale.to(pos.device)
        centre = data.centre_mean.to(pos.device) + scale * pos
        if progress < config.posenet_warmup:
            gt_centre = -torch.einsum("nji,nj->ni", batch["rotation"], batch["translation"])
            return L.posenet_direct(centre, quat, gt_centre, batch["rotation"], scale)
        return L.posenet_geometric(centre, quat, batch["scene"], bearings)
    if config.loss == "l5-lrec-lab":
        metres = None
        if config.coord_loss == "metres":
            metres = (data.label_to_instance.to(output.device), data.instance_unwhitening.to(output.device))
        return L.l5_lrec_lab(output, labels, batch["local"], nl, config.l5_weight, weights, metres)
    scene = L.scene_from_pred(output, nl, data.coord_mean.to(output.device), data.coord_scale.to(output.device))
    if config.loss == "l1-repr":
        return L.l1_repr(scene, batch["rotation"], batch["translation"], bearings)
    if config.loss == "l2-rec":
        return L.l2_rec(scene, batch["scene"])
    if config.loss == "l3-rec-repr":
        return L.l3_rec_repr(scene, batch["scene"], batch["rotation"], batch["translation"], bearings, config.alpha)
    return L.l4_rec_lab(output, labels, scene, batch["scene"], nl, config.l4_weight, weights)


def predicted_scene(config: TrainConfig, output: torch.Tensor, batch, data: Data):
    """``(scene [N,h,w,3], keep [N,h,w])``: the points gucr would use, as in its metric.

    L5: argmax label, unwhitened with its statistics, kept where that label is
    an instance. L4: predicted scene coordinates where the argmax is an
    instance. L1-L3 predict no labels: the true instance mask ("GT mask" in the paper).
    """
    nl = data.num_labels
    dev = output.device
    if config.loss in ("l5-lrec-lab", "l4-rec-lab"):
        lab = output[:, :nl].argmax(dim=1)
    else:
        lab = batch["labels"]
    if config.loss == "l5-lrec-lab":
        local = output[:, nl : nl + 3].permute(0, 2, 3, 1)
        return L.unwhiten(lab, local, data.label_to_instance.to(dev), data.instance_mean.to(dev), data.instance_unwhitening.to(dev))
    scene = L.scene_from_pred(output, nl, data.coord_mean.to(dev), data.coord_scale.to(dev))
    return scene, (data.label_to_instance.to(dev)[lab.clamp(min=0)] >= 0) & (lab >= 0)


def rotation_error_deg(r_pred: torch.Tensor, r_gt: torch.Tensor) -> torch.Tensor:
    """Angle of ``r_pred r_gt^T`` in degrees, per sample."""
    rel = r_pred @ r_gt.transpose(1, 2)
    cos = ((rel.diagonal(dim1=1, dim2=2).sum(-1) - 1) / 2).clamp(-1, 1)
    return torch.rad2deg(torch.acos(cos))


@torch.no_grad()
def evaluate(config: TrainConfig, model, data: Data, ids: np.ndarray, device: torch.device) -> dict[str, float]:
    """Held-out loss and accuracy (% of kept pixels within 0.5 m / 1 m, label accuracy; PoseNet: pose errors)."""
    model.eval()
    bearings = data.bearings.to(device)
    hits05 = hits1 = total = correct = labelled = 0
    loss_sum, n = 0.0, 0
    pos_err, rot_err = [], []
    for start in range(0, len(ids), config.batch_size):
        chunk = torch.from_numpy(ids[start : start + config.batch_size])
        batch = {k: v.to(device) for k, v in data.batch(chunk).items()}
        out = model(normalise(batch["image"]))
        loss_sum += float(compute_loss(config, out, batch, data, bearings)) * len(chunk)
        n += len(chunk)
        if config.loss == "posenet":
            pos, quat = out
            centre = data.centre_mean.to(device) + data.centre_scale.to(device) * pos
            gt_centre = -torch.einsum("nji,nj->ni", batch["rotation"], batch["translation"])
            pos_err += (centre - gt_centre).norm(dim=-1).tolist()
            rot_err += rotation_error_deg(L.quaternion_to_matrix(quat), batch["rotation"]).tolist()
            continue
        scene, keep = predicted_scene(config, out, batch, data)
        keep = keep & (batch["labels"] >= 0)  # void and masked pixels are not scored
        h, t = L.within(scene, batch["scene"], keep, 0.5)
        h1, _ = L.within(scene, batch["scene"], keep, 1.0)
        hits05, hits1, total = hits05 + h, hits1 + h1, total + t
        if config.loss in ("l5-lrec-lab", "l4-rec-lab"):
            scored = batch["labels"] >= 0
            correct += int(((out[:, : data.num_labels].argmax(1) == batch["labels"]) & scored).sum())
            labelled += int(scored.sum())
    model.train()
    pct = (lambda a: 100.0 * a / total) if total else (lambda a: float("nan"))
    if n == 0:
        return {k: float("nan") for k in LOG_FIELDS if k.startswith("holdout_")}
    return {
        "holdout_loss": loss_sum / max(n, 1),
        "holdout_pct_within_0_5m": pct(hits05),
        "holdout_pct_within_1m": pct(hits1),
        "holdout_label_accuracy": 100.0 * correct / labelled if labelled else float("nan"),
        "holdout_median_position_m": float(np.median(pos_err)) if pos_err else float("nan"),
        "holdout_median_rotation_deg": float(np.median(rot_err)) if rot_err else float("nan"),
    }


def _dist_info() -> tuple[int, int, bool]:
    """``(rank, world size, distributed)``; distributed under torchrun (``LOCAL_RANK`` set), even with one process."""
    world = int(os.environ.get("WORLD_SIZE", 1))
    rank = int(os.environ.get("RANK", 0))
    return rank, world, "LOCAL_RANK" in os.environ or world > 1


def prepare_cache(config: TrainConfig, rank: int = 0, world: int = 1) -> Path:
    """The cache path, building the cache (on rank 0) when it is missing."""
    path = Path(config.cache) if config.cache else Path(config.out) / "cache.npz"
    if rank == 0 and not path.exists():
        build_cache(config.data, config.map, path, config.input_width, config.input_height, config.output_stride, progress=not config.quiet)
    if dist.is_initialized():
        dist.barrier()
    return path


def train(config: TrainConfig, stop_after_epoch: int | None = None, stop_after_step: int | None = None) -> dict:
    """Runs training; returns ``{"model", "data", "config", "history", "checkpoint"}``.

    ``stop_after_epoch`` ends the run after that epoch's checkpoint (the schedule
    is unchanged), so that ``--resume`` can continue it exactly: the checkpoint
    holds the optimiser state and the global torch generator (dropout).
    ``stop_after_step`` does the same within an epoch: the checkpoint then also
    holds the position in the epoch's order, the augmentation generator and the
    epoch's partial loss (as the ``--checkpoint-every-s`` checkpoints do).
    """
    config.validate()
    rank, world, distributed = _dist_info()
    out = Path(config.out)
    resume_state = None
    if config.resume:
        resume_state = torch.load(config.resume, map_location="cpu", weights_only=False)
        saved = TrainConfig.from_dict(resume_state["config"])
        config = replace(saved, out=config.out, resume=config.resume, quiet=config.quiet, device=config.device, threads=config.threads)
    device = select_device(config.device)
    if distributed and config.time_budget_s > 0:
        raise ValueError("--time-budget-s is not supported under torchrun (ranks would stop at different steps); use --max-steps")
    own_group = distributed and not dist.is_initialized()
    if own_group:
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    if config.threads > 0:
        torch.set_num_threads(config.threads)
    seed_everything(config.seed)
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
    cache_path = prepare_cache(config, rank, world)
    data = Data(load_cache(cache_path, config.input_width, config.input_height, config.output_stride), config.holdout_every)
    model = build_model(data.num_labels, config)
    if config.init_from and resume_state is None:
        loaded = load_matching_weights(model, config.init_from)
        if rank == 0 and not config.quiet:
            print(f"--init-from {config.init_from}: {loaded} tensors loaded", flush=True)
    if config.freeze_encoder and not config.init_from and not config.resume and rank == 0:
        print("warning: --freeze-encoder without --init-from keeps a random encoder", flush=True)
    model = model.to(device)
    wrapped = model
    if distributed:
        wrapped = torch.nn.parallel.DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)
    optimiser = torch.optim.Adam([p for p in wrapped.parameters() if p.requires_grad], lr=config.lr, weight_decay=config.weight_decay)
    per_rank = math.ceil(len(data.train_idx) / world)
    steps_per_epoch = max(1, math.ceil(per_rank / config.batch_size))
    max_steps = config.max_steps or config.planned_epochs() * steps_per_epoch
    epochs = math.ceil(max_steps / steps_per_epoch)
    step, first_epoch, elapsed0 = 0, 0, 0.0
    history: list[dict] = []
    if resume_state is not None:
        model.load_state_dict(resume_state["model"])
        optimiser.load_state_dict(resume_state["optimiser"])
        step, first_epoch = resume_state["step"], resume_state["epoch"] + 1
        if resume_state.get("within_epoch") is not None:
            first_epoch = resume_state["epoch"]
        elapsed0 = resume_state.get("elapsed_s", 0.0)
        torch.set_rng_state(resume_state["torch_rng"])
        history = resume_state.get("history", [])
    bearings = data.bearings.to(device)
    log_path = out / "log.csv"
    if rank == 0 and (resume_state is None or not log_path.exists()):
        with log_path.open("w", newline="") as f:
            csv.writer(f).writerow(LOG_FIELDS)
    started = time.time()
    images = 0
    ckpt_path = out / "checkpoint.pt"
    show = rank == 0 and not config.quiet
    # With a time budget (and no step count) the bar counts seconds of training, not steps.
    by_time = config.time_budget_s > 0 and not config.max_steps and not config.epochs
    if show:
        from tqdm import tqdm  # noqa: PLC0415

        if by_time:
            bar = tqdm(total=int(config.time_budget_s), initial=int(elapsed0), unit="s", desc=f"train {config.loss}")
        else:
            bar = tqdm(total=max_steps, initial=step, unit="step", desc=f"train {config.loss}")
    if len(data.holdout_idx) == 0 and show:
        bar.write(f"no held-out frames ({len(data.train_idx)} frames, --holdout-every {config.holdout_every}): "
                  "the per-epoch check is skipped")
    per_label = getattr(model, "per_label", False)
    schedule = (lambda p: onecycle_factor(p, config.warmup)) if config.schedule == "onecycle" else (lambda p: lr_factor(p, 1))
    if resume_state is None:
        for group in optimiser.param_groups:
            group["lr"] = config.lr * schedule(0.0)
    done = step >= max_steps
    within = resume_state.get("within_epoch") if resume_state is not None else None
    last_save, stopped = time.time(), False
    for epoch in range(first_epoch, epochs):
        if done:
            break
        gen = torch.Generator().manual_seed(config.seed * 1_000_003 + epoch)
        order = torch.from_numpy(data.train_idx)[torch.randperm(len(data.train_idx), generator=gen)]
        order = order[rank::world]
        loss_sum, loss_n, first_start = 0.0, 0, 0
        if within is not None:
            # A mid-epoch checkpoint: the same order, continued where it stopped.
            gen.set_state(within["generator"])
            loss_sum, loss_n, first_start = within["loss_sum"], within["loss_n"], within["next_start"]
            within = None
        for start in range(first_start, len(order), config.batch_size):
            if done:
                break
            ids = order[start : start + config.batch_size]
            batch = data.batch(ids)
            if config.roll:
                w = batch["labels"].shape[-1]
                shifts = torch.randint(0, w, (len(ids),), generator=gen).tolist()
                batch = roll_batch(batch, shifts, config.output_stride)
            batch["image"] = colour_jitter(batch["image"], config.jitter, gen)
            batch = {k: v.to(device, non_blocking=True) for k, v in batch.items()}
            image = normalise(batch["image"])
            # The per-label readout learns each label's regressor from that label's pixels (teacher forcing).
            output = wrapped(image, batch["labels"]) if per_label else wrapped(image)
            progress = step / max_steps
            if config.time_budget_s > 0:
                progress = max(progress, (elapsed0 + time.time() - started) / config.time_budget_s)
            loss = compute_loss(config, output, batch, data, bearings, progress)
            if not torch.isfinite(loss.detach()):
                raise FloatingPointError(f"the loss is {float(loss)} at step {step}: lower --lr or check the data")
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
            step += 1
            trained = elapsed0 + time.time() - started
            progress = step / max_steps
            if config.time_budget_s > 0:
                progress = max(progress, trained / config.time_budget_s)
            lr = config.lr * schedule(progress)
            for group in optimiser.param_groups:
                group["lr"] = lr
            done = progress >= 1
            images += len(ids) * world
            loss_sum += loss.item()
            loss_n += 1
            if show:
                bar.update(int(trained) - bar.n if by_time else 1)
                bar.set_postfix(loss=f"{float(loss):.3f}", lr=f"{lr:.2e}", epoch=epoch, step=step)
            next_start = start + config.batch_size
            stop_here = stop_after_step is not None and step >= stop_after_step
            timed = config.checkpoint_every_s > 0 and time.time() - last_save >= config.checkpoint_every_s
            mid_epoch = not done and next_start < len(order)
            if rank == 0 and mid_epoch and (stop_here or timed):
                within_state = {"next_start": next_start, "generator": gen.get_state(), "loss_sum": loss_sum, "loss_n": loss_n}
                save_checkpoint(ckpt_path, model, optimiser, config, step, epoch, trained, history, data, within_state)
                last_save = time.time()
            if stop_here and mid_epoch:
                stopped = True
                break
        if stopped:
            break
        if rank == 0:
            row = {
                "epoch": epoch,
                "step": step,
                "lr": optimiser.param_groups[0]["lr"],
                "train_loss": loss_sum / max(loss_n, 1),
                **evaluate(config, model, data, data.holdout_idx, device),
                "elapsed_s": elapsed0 + time.time() - started,
                "images_per_s": images / max(time.time() - started, 1e-9),
            }
            history.append(row)
            with log_path.open("a", newline="") as f:
                csv.writer(f).writerow([row[k] for k in LOG_FIELDS])
            if show:
                total_steps = "" if by_time else f"/{max_steps}"
                bar.write(
                    f"epoch {epoch}: step {step}{total_steps} {row['elapsed_s']:.0f} s, train loss {row['train_loss']:.4f}, held-out "
                    f"{row['holdout_pct_within_0_5m']:.1f}% within 0.5 m, labels {row['holdout_label_accuracy']:.1f}%"
                )
            save_checkpoint(ckpt_path, model, optimiser, config, step, epoch, row["elapsed_s"], history, data)
            last_save = time.time()
        if stop_after_epoch is not None and epoch >= stop_after_epoch:
            break
    if show:
        bar.close()
    if distributed:
        dist.barrier()
    if own_group:
        dist.destroy_process_group()
    return {"model": model, "data": data, "config": config, "history": history, "checkpoint": ckpt_path}


def load_matching_weights(model: torch.nn.Module, checkpoint: str | Path) -> int:
    """Copies every tensor of ``checkpoint``'s model whose name and shape match ``model``'s; returns how many.

    Layers sized by the label table (the classifier, per-label readouts) differ
    between cities and keep their fresh initialisation. Raises ``ValueError``
    when nothing matches (another architecture).
    """
    path = Path(checkpoint)
    if not path.is_file():
        raise FileNotFoundError(f"--init-from {path} does not exist: pass a checkpoint.pt written by the trainer")
    state = torch.load(path, map_location="cpu", weights_only=False)
    source = state.get("model", state)
    own = model.state_dict()
    matched = {k: v for k, v in source.items() if k in own and own[k].shape == v.shape}
    if not matched:
        raise ValueError(f"--init-from {path}: no tensor matches this network (another --backbone or width?)")
    own.update(matched)
    model.load_state_dict(own)
    return len(matched)


def save_checkpoint(
    path: Path, model, optimiser, config: TrainConfig, step: int, epoch: int, elapsed: float, history, data: Data,
    within_epoch: dict | None = None,
) -> None:
    """Writes the checkpoint atomically (model, optimiser, schedule, config, progress).

    ``within_epoch`` (a checkpoint taken inside ``epoch``) holds where the
    epoch's order continues, its augmentation generator and its partial loss.
    """
    tmp = path.with_suffix(".tmp")
    torch.save(
        {
            "model": model.state_dict(),
            "optimiser": optimiser.state_dict(),
            "config": config.to_dict(),
            "step": step,
            "epoch": epoch,
            "elapsed_s": elapsed,
            "history": history,
            "num_labels": data.num_labels,
            "torch_rng": torch.get_rng_state(),
            "normalisation": data.normalisation(),
            "within_epoch": within_epoch,
        },
        tmp,
    )
    tmp.replace(path)

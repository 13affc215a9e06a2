"""`fit`: joint training of RS-Net and its co-learning heads; resumable, DDP-capable.

Loss = W_SPECTRUM * MSE(spectrum) + W_CLASS * CE(class) + W_FRICTION * GaussianNLL(friction).
Run under `torchrun --nproc_per_node K` for data-parallel training (gloo on CPU, NCCL on
CUDA); rank 0 writes checkpoints and the history.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch.nn import functional as F
from torch.nn.parallel import DistributedDataParallel
from tqdm import tqdm

from terraspec_train.data.families import family_index
from terraspec_train.data.generate import load_split, select
from terraspec_train.data.manifest import read_manifest
from terraspec_train.model import RSNet, build_model, load_densenet_trunk, model_from_config

#: Loss weights. MSE of reflectance is ~1e-3 when good, CE ~0.1, NLL ~-3: the weights
#: put the spectrum first (the paper's objective) and keep the heads from dominating.
W_SPECTRUM = 100.0
W_CLASS = 0.5
W_FRICTION = 0.1
LR_FLOOR = 0.02  # cosine schedule ends at LR_FLOOR * lr


@dataclass
class FitConfig:
    """Arguments of `fit` (also stored in every checkpoint)."""

    data: str
    out: str
    preset: str = "cell"
    epochs: int = 20
    batch_size: int = 64
    lr: float = 1e-3
    seed: int = 0
    max_minutes: float = 0.0  # 0 = no wall-clock budget
    threads: int = 2
    device: str = "auto"
    trunk_weights: str = ""  # local torchvision DenseNet-169 state dict
    freeze_trunk: bool = False
    limit_train: int = 0  # use only the first N training patches (0 = all)
    init_from: str = ""  # checkpoint whose tensors of matching name and shape start a fresh run
    exclude_family: str = ""  # render family left out of train and val (leave-one-family-out)


def joint_loss(out: tuple[torch.Tensor, torch.Tensor, torch.Tensor], spec: torch.Tensor,
               label: torch.Tensor, fric: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]:
    """The weighted joint loss and its parts."""
    s, logits, fr = out
    mse = F.mse_loss(s, spec)
    ce = F.cross_entropy(logits, label)
    mu, logvar = fr[:, 0], fr[:, 1]
    # No-go classes (VAST sand) carry NaN friction: no friction target, still a class.
    ok = torch.isfinite(fric)
    f = torch.where(ok, fric, mu.detach())
    nll_i = 0.5 * (logvar + (f - mu) ** 2 * torch.exp(-logvar))
    nll = (nll_i * ok).sum() / ok.sum().clamp(min=1)
    total = W_SPECTRUM * mse + W_CLASS * ce + W_FRICTION * nll
    return total, {"mse": mse.item(), "ce": ce.item(), "nll": nll.item()}


def to_input(rgb: torch.Tensor) -> torch.Tensor:
    """uint8 NHWC -> float NCHW in [0, 1] (the same scaling the ONNX graph does)."""
    return rgb.permute(0, 3, 1, 2).float() * (1.0 / 255.0)


def augment(x: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    """Random rotation by k*90 degrees and flip: ground seen from above has no 'up'."""
    k = int(torch.randint(0, 4, (1,), generator=gen))
    x = torch.rot90(x, k, dims=(2, 3))
    if int(torch.randint(0, 2, (1,), generator=gen)):
        x = torch.flip(x, dims=(3,))
    return x


def _device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def _tensors(root: Path, split: str, limit: int = 0, exclude_family: str = "") -> dict[str, torch.Tensor]:
    arr = load_split(root, split)
    if exclude_family:
        arr = select(arr, arr["family"] != family_index(exclude_family))
    n = limit or len(arr["label"])
    return {"rgb": torch.from_numpy(arr["rgb"][:n]), "spectrum": torch.from_numpy(arr["spectrum"][:n]),
            "label": torch.from_numpy(arr["label"][:n].astype(np.int64)),
            "friction": torch.from_numpy(arr["friction"][:n])}


@torch.no_grad()
def validate(model: RSNet, data: dict[str, torch.Tensor], device: torch.device, batch: int = 256) -> dict[str, float]:
    """Spectral MSE, accuracy, friction MAE and joint loss on a split."""
    model.eval()
    n = len(data["label"])
    tot = {"loss": 0.0, "mse": 0.0, "acc": 0.0, "fric_mae": 0.0}
    for i in range(0, n, batch):
        sl = slice(i, i + batch)
        out = model(to_input(data["rgb"][sl]).to(device))
        spec, lab, fr = (data[k][sl].to(device) for k in ("spectrum", "label", "friction"))
        loss, parts = joint_loss(out, spec, lab, fr)
        m = len(lab)
        tot["loss"] += loss.item() * m
        tot["mse"] += parts["mse"] * m
        tot["acc"] += (out[1].argmax(1) == lab).float().sum().item()
        tot["fric_mae"] += (out[2][:, 0] - fr).abs().nan_to_num(0.0).sum().item()
    return {k: v / n for k, v in tot.items()}


def _dist_setup() -> tuple[int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    return (dist.get_rank(), world) if world > 1 else (0, 1)


def lr_at(cfg: FitConfig, progress: float) -> float:
    """Cosine schedule from lr to LR_FLOOR * lr over progress 0..1."""
    t = min(1.0, max(0.0, progress))
    return cfg.lr * (LR_FLOOR + (1 - LR_FLOOR) * 0.5 * (1 + math.cos(math.pi * t)))


class Schedule:
    """Training progress: the larger of epoch progress and used share of the time budget."""

    def __init__(self, cfg: FitConfig, start: float) -> None:
        self.cfg, self.start = cfg, start

    def progress(self, epoch: float) -> float:
        """Progress in [0, 1] at fractional epoch `epoch`."""
        p = epoch / max(1, self.cfg.epochs)
        if self.cfg.max_minutes > 0:
            p = max(p, (time.time() - self.start) / (self.cfg.max_minutes * 60))
        return p


def _save(path: Path, model: RSNet, opt: torch.optim.Optimizer, state: dict, cfg: FitConfig) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save({"model": model.state_dict(), "model_config": model.config(), "optimizer": opt.state_dict(),
                "state": state, "fit_config": asdict(cfg)}, tmp)
    tmp.replace(path)


def load_checkpoint(path: Path) -> tuple[RSNet, dict]:
    """Rebuild the model from a checkpoint; returns (model in eval mode, checkpoint dict)."""
    ck = torch.load(path, map_location="cpu", weights_only=False)
    model = model_from_config(ck["model_config"])
    model.load_state_dict(ck["model"])
    return model.eval(), ck


def warm_start(model: RSNet, path: Path) -> tuple[int, list[str]]:
    """Copy every tensor of checkpoint `path` whose name and shape match into `model`.

    Returns (tensors copied, names of the model's tensors left as initialised), so a run
    can start from a trained trunk after a head changed shape.
    """
    theirs = torch.load(path, map_location="cpu", weights_only=False)["model"]
    ours = model.state_dict()
    picked = {k: v for k, v in theirs.items() if k in ours and ours[k].shape == v.shape}
    model.load_state_dict(picked, strict=False)
    return len(picked), sorted(k for k in ours if k not in picked)


def _build(cfg: FitConfig, n_bands: int, n_classes: int) -> RSNet:
    model = build_model(cfg.preset, n_bands, n_classes)
    if cfg.trunk_weights:
        n = load_densenet_trunk(model, Path(cfg.trunk_weights), cfg.freeze_trunk)
        print(f"fit: loaded {n} trunk tensors from {cfg.trunk_weights}")
    return model


def _train_epoch(ddp: torch.nn.Module, opt: torch.optim.Optimizer, train: dict[str, torch.Tensor],
                 perm: torch.Tensor, cfg: FitConfig, device: torch.device, gen: torch.Generator,
                 sched: tuple[Schedule, int], show: bool, desc: str) -> tuple[dict[str, float], int, bool]:
    """One pass over `perm`; returns (mean parts, samples seen, stopped by the deadline)."""
    ddp.train()
    sums = {"loss": 0.0, "mse": 0.0, "ce": 0.0, "nll": 0.0}
    seen, steps, stopped = 0, 0, False
    schedule, epoch = sched
    n_steps = max(1, math.ceil(len(perm) / cfg.batch_size))
    bar = tqdm(range(0, len(perm), cfg.batch_size), desc=desc, unit="batch", disable=not show, leave=False)
    for i in bar:
        progress = schedule.progress(epoch + steps / n_steps)
        for g in opt.param_groups:
            g["lr"] = lr_at(cfg, progress)
        idx = perm[i:i + cfg.batch_size]
        x = augment(to_input(train["rgb"][idx]), gen).to(device)
        spec, lab, fr = (train[k][idx].to(device) for k in ("spectrum", "label", "friction"))
        loss, parts = joint_loss(ddp(x), spec, lab, fr)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sums["loss"] += loss.item()
        for k, v in parts.items():
            sums[k] += v
        seen += len(idx)
        steps += 1
        bar.set_postfix(loss=f"{loss.item():.3f}", mse=f"{parts['mse']:.4f}")
        if cfg.max_minutes > 0 and _any_rank(progress >= 1.0):
            stopped = True
            break
    return {k: v / max(1, steps) for k, v in sums.items()}, seen, stopped


def _any_rank(flag: bool) -> bool:
    if not dist.is_initialized():
        return flag
    t = torch.tensor([1.0 if flag else 0.0])
    dist.all_reduce(t)
    return bool(t.item() > 0)


def fit(cfg: FitConfig) -> dict:
    """Train (or resume from out/last.pt) and return the final state.

    Checkpoints: out/last.pt after every epoch (and when the time budget ends) and
    out/best.pt at the best validation loss; out/history.jsonl holds one line per epoch.
    """
    rank, world = _dist_setup()
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed + rank)
    device = _device(cfg.device)
    root, out = Path(cfg.data), Path(cfg.out)
    man = read_manifest(root)
    train = _tensors(root, "train", cfg.limit_train, cfg.exclude_family)
    val = _tensors(root, "val", 0, cfg.exclude_family)
    model = _build(cfg, len(man["wavelengths_nm"]), len(man["classes"])).to(device)
    if tuple(man["input_hw"]) != model.preset.input_hw:
        raise ValueError(f"dataset patches are {man['input_hw']} but preset {cfg.preset} "
                         f"takes {list(model.preset.input_hw)}")
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=cfg.lr)
    state = {"epoch": 0, "best_val": float("inf"), "train_seconds": 0.0, "samples": 0}
    out.mkdir(parents=True, exist_ok=True)
    if (out / "last.pt").exists():
        ck = torch.load(out / "last.pt", map_location=device, weights_only=False)
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        state = ck["state"]
        if rank == 0:
            print(f"fit: resuming from {out / 'last.pt'} at epoch {state['epoch']}")
    elif cfg.init_from:
        loaded, fresh = warm_start(model, Path(cfg.init_from))
        if rank == 0:
            print(f"fit: {loaded} tensors from {cfg.init_from}, {len(fresh)} fresh: {', '.join(fresh) or '-'}")
    ddp = DistributedDataParallel(model) if world > 1 else model
    gen = torch.Generator().manual_seed(cfg.seed * 1000 + rank)
    schedule = Schedule(cfg, time.time())
    stopped = False
    while state["epoch"] < cfg.epochs and not stopped:
        ep = state["epoch"]
        perm = torch.randperm(len(train["label"]), generator=torch.Generator().manual_seed(cfg.seed + ep))
        perm = perm[rank::world]
        t0 = time.time()
        parts, seen, stopped = _train_epoch(ddp, opt, train, perm, cfg, device, gen, (schedule, ep),
                                            rank == 0, f"epoch {ep + 1}/{cfg.epochs}")
        dt = time.time() - t0
        state["train_seconds"] += dt
        state["samples"] += seen * world
        if stopped and seen < len(perm):
            # A partial epoch is kept (weights) but counted as not finished.
            state["partial_epoch"] = ep
        else:
            state["epoch"] = ep + 1
        if rank == 0:
            v = validate(model, val, device)
            rec = {"epoch": ep + 1, "lr": opt.param_groups[0]["lr"], "train": parts, "val": v,
                   "samples_per_s": seen * world / dt, "seconds": dt, "partial": stopped}
            with (out / "history.jsonl").open("a") as fh:
                fh.write(json.dumps(rec) + "\n")
            if v["loss"] < state["best_val"]:
                state["best_val"] = v["loss"]
                _save(out / "best.pt", model, opt, state, cfg)
            _save(out / "last.pt", model, opt, state, cfg)
            print(f"fit: epoch {ep + 1} train loss {parts['loss']:.4f} val mse {v['mse']:.5f} "
                  f"acc {v['acc']:.3f} fric MAE {v['fric_mae']:.4f} {rec['samples_per_s']:.1f} samples/s")
    if rank == 0:
        print(f"fit: done, {state['epoch']} epochs, {state['samples']} samples in "
              f"{state['train_seconds'] / 60:.1f} min, best val loss {state['best_val']:.4f} -> {out}")
    if dist.is_initialized():
        dist.barrier()
        dist.destroy_process_group()
    return state

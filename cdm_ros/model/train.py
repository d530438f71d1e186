"""The training loop shared by every part (sdf, classifier, denoiser, denoiser_nosdf).

`train_part` runs one `Part` (see `parts.py`) to its planned number of steps or its time
budget, whichever comes first, with
- AdamW, linear warm-up then cosine decay to `final_lr_fraction` of the peak, gradient
  clipping, and an exponential moving average (EMA) of the weights (what is validated
  and exported);
- a tqdm bar with the running loss; periodic validation (`Part.validate`, EMA weights);
- checkpoints every `CKPT_EVERY_S` and at the end (atomic), with the model, EMA,
  optimiser, step, RNG states and time spent: a second run with the same arguments
  resumes where the first stopped and ends with the same weights as one uninterrupted
  run (CPU, same thread count);
- OUT/<part>/metrics.json at the end: final validation, steps, wall-clock time.

Schedule length: `--steps` if given, else the part's default, and then the decay
follows the step count; with `--minutes` the decay's progress is the larger of the
step fraction and the fraction of the time budget spent (with `--minutes` alone, the
clock only), so it ends exactly when the budget does, whatever the machine's load.
Runs planned by steps alone never look at the clock: they are deterministic.
All random draws of a one-process run come from one NumPy generator seeded by
(seed, part).

Distributed (`world`, see distributed.py): DistributedDataParallel over the ranks;
- each rank draws its batches from its own disjoint block of the training data
  (`Part.shard`), with the generator `distributed.rank_rng(seed, part, rank, step)`;
- the batch of a part is per process: the global batch is world size x batch. The
  learning rate is the part's, not scaled with the world size: AdamW's steps do not
  grow with the gradient's scale the way SGD's do (the linear scaling rule is SGD's),
  the parts' peak rates were tuned at their default batches and are near the edge of
  stability already (warm-up 200-500 steps), and a run with N ranks of batch b then is
  a one-process run of batch N x b (test_model_distributed). --lr scales it by hand;
- every rank keeps model, EMA and optimiser identical (DDP averages the gradients
  before the clipping, which therefore sees the global batch's gradient); rank 0 alone
  validates (on the whole held-out set, the others wait at the next all-reduce) and
  writes the checkpoint, log.jsonl and metrics.json (atomically); every rank reads the
  checkpoint to resume or start (--init-from) as one process does;
- one all-reduce per step gives every rank the mean loss (logged) and rank 0's clock:
  under a time budget every rank then takes the same learning rate and stops at the
  same step (a rank that stopped alone would leave the others waiting forever).
"""

from __future__ import annotations

import copy
import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from cdm_ros.files import write_json_atomic
from cdm_ros.model import checkpoint
from cdm_ros.model.distributed import SINGLE, World, rank_rng

CKPT_EVERY_S = 120.0
"""Seconds between periodic checkpoints."""

ESTIMATE_EVERY_STEPS = 100
"""Under a time budget, the progress bar's total is re-estimated this often."""


@dataclass
class Hyper:
    """Optimisation settings of a part."""

    lr: float
    batch: int
    steps: int
    """Planned steps when neither --steps nor --minutes is given."""
    weight_decay: float = 0.0
    warmup_steps: int = 200
    final_lr_fraction: float = 0.05
    ema_decay: float = 0.999
    grad_clip: float = 1.0
    val_every_s: float = 300.0
    """Seconds between validations (also run once at the end)."""


class Part:
    """One trainable network: what `train_part` needs from it.

    Subclasses set `name`, `hyper`, `model` and implement `batch` and `batch_loss`
    (and `shard` to train distributed); `validate` and `progress` are optional.
    """

    name: str
    hyper: Hyper
    model: torch.nn.Module

    def batch(self, rng: np.random.Generator) -> dict[str, torch.Tensor]:
        """One training batch drawn with rng (all randomness from rng), on the device."""
        raise NotImplementedError

    def batch_loss(self, model: torch.nn.Module, batch: dict[str, torch.Tensor]
                   ) -> torch.Tensor:
        """The loss of `batch` under `model` (the part's network; a mean over the batch,
        so the mean of equal-sized batches' losses is their union's)."""
        raise NotImplementedError

    def loss(self, rng: np.random.Generator) -> torch.Tensor:
        """The loss of one batch drawn with rng."""
        return self.batch_loss(self.model, self.batch(rng))

    def shard(self, rank: int, size: int) -> None:
        """Keep only rank `rank`'s share of `size` disjoint shares of the training data."""
        raise NotImplementedError(f"{self.name} cannot be trained on several processes")

    def validate(self, model: torch.nn.Module) -> dict:
        """Held-out metrics of `model` (the EMA copy); {} if the part has none."""
        return {}

    def config(self) -> dict:
        """JSON-able settings that must match for a resume (sizes, schedule, data)."""
        return {}

    @staticmethod
    def progress(metrics: dict) -> str:
        """A few metrics for the progress bar."""
        return ""


def lr_factor(step: int, planned: int | None, hyper: Hyper,
              time_fraction: float = 0.0) -> float:
    """Learning-rate multiplier: linear warm-up, then cosine to final_lr_fraction.

    The decay's progress is the larger of the step fraction (of `planned`) and
    `time_fraction` (of a time budget), so a run whose throughput drops still ends its
    decay at the deadline.
    """
    if step < hyper.warmup_steps:
        return (step + 1) / hyper.warmup_steps
    t = time_fraction
    if planned is not None:
        t = max(t, (step - hyper.warmup_steps) / max(1, planned - hyper.warmup_steps))
    t = min(1.0, t)
    low = hyper.final_lr_fraction
    return low + (1 - low) * 0.5 * (1 + math.cos(math.pi * t))


def _param_groups(model: torch.nn.Module, weight_decay: float) -> list[dict]:
    """Weight decay on matrices only (not on biases, FiLM offsets or 1-D parameters)."""
    decay = [p for p in model.parameters() if p.requires_grad and p.ndim >= 2]
    no_decay = [p for p in model.parameters() if p.requires_grad and p.ndim < 2]
    return [{"params": decay, "weight_decay": weight_decay},
            {"params": no_decay, "weight_decay": 0.0}]


@torch.no_grad()
def _ema_update(ema: torch.nn.Module, model: torch.nn.Module, step: int, decay: float) -> None:
    d = min(decay, (1 + step) / (10 + step))  # short memory early, while weights move fast
    for pe, p in zip(ema.parameters(), model.parameters()):
        pe.lerp_(p, 1 - d)
    for be, b in zip(ema.buffers(), model.buffers()):
        be.copy_(b)


def _is_finished(state: dict) -> bool:
    over_time = state["budget_s"] is not None and state["elapsed_s"] >= state["budget_s"]
    return over_time or (state["planned"] is not None and state["step"] >= state["planned"])


class _LossNet(torch.nn.Module):
    """The part's network behind a forward that returns a batch's loss: what DDP wraps.
    DDP synchronises gradients only for what runs through its forward, and the parts
    call their networks in their own ways (the SDF nets through forward_link)."""

    def __init__(self, part: Part) -> None:
        super().__init__()
        self.model = part.model
        self.part = part  # not a Module: a plain attribute

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.part.batch_loss(self.model, batch)


def _loss_net(part: Part, world: World) -> torch.nn.Module:
    net = _LossNet(part)
    if not world.distributed:
        return net
    device_ids = [world.device.index] if world.backend == "nccl" else None
    return torch.nn.parallel.DistributedDataParallel(net, device_ids=device_ids)


def n_params(model: torch.nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def _architecture(config: dict) -> dict:
    """A part's config without the data it was trained on: what --init-from must match
    (fine-tuning on another dataset is what it is for)."""
    return {k: v for k, v in config.items() if k != "data"}


def train_part(part: Part, out_dir: Path, seed: int, steps: int | None = None,
               minutes: float | None = None, stop_at: int | None = None,
               show_progress: bool = True, init_from: Path | None = None,
               world: World = SINGLE) -> dict:
    """Train `part` into OUT/<part.name>/ (resuming from its checkpoint); returns metrics.

    steps: schedule length in steps (default `part.hyper.steps`, unless a time budget
    alone is given); minutes: time budget of the part, counting the runs it resumes (rank
    0's is taken); stop_at: stop this run after that step without finishing (tests of
    resume). init_from: a `cdm train --out` folder whose checkpoint of this part
    starts the weights (its EMA, for model and EMA alike) of a fresh run: a longer run
    that builds on a finished one, with its own optimiser, schedule and budget.
    world: this process's place in a distributed run (module docstring); every rank
    calls train_part with the same arguments.
    """
    part_dir = Path(out_dir) / part.name
    part_dir.mkdir(parents=True, exist_ok=True)
    if world.distributed:
        part.shard(world.rank, world.size)
    path = part_dir / checkpoint.CKPT_NAME
    hyper = part.hyper
    model = part.model
    ema = copy.deepcopy(model).eval()
    for p in ema.parameters():
        p.requires_grad_(False)
    opt = torch.optim.AdamW(_param_groups(model, hyper.weight_decay), lr=hyper.lr)
    rng = np.random.default_rng([seed, sum(part.name.encode())])
    budget_s = None if minutes is None else world.broadcast([60.0 * minutes])[0]
    planned = steps if steps is not None else (None if budget_s else hyper.steps)
    state = {"step": 0, "planned": planned, "elapsed_s": 0.0, "history": [],
             "loss": None, "budget_s": budget_s}
    # The time budget is not part of the settings: a part keeps the budget it started
    # with (under `--part all` each part's share depends on when it starts).
    settings = {"part": part.name, "config": part.config(), "hyper": asdict(hyper),
                "seed": seed, "steps": steps}
    if init_from is not None:
        settings["init_from"] = str(init_from)
    if world.distributed:  # a resume on another world size would draw other batches
        settings["world_size"] = world.size
    if path.exists():
        ckpt = checkpoint.load(path)
        if ckpt["settings"] != settings:
            raise RuntimeError(f"{path} was written with other settings; remove it or use "
                               f"the same arguments.\n saved: {ckpt['settings']}\n now:   "
                               f"{settings}")
        state = ckpt["state"]
        metrics_path = part_dir / "metrics.json"
        if _is_finished(state) and metrics_path.exists():
            return json.loads(metrics_path.read_text())  # nothing left to do
        model.load_state_dict(ckpt["model"])
        ema.load_state_dict(ckpt["ema"])
        opt.load_state_dict(ckpt["optimizer"])
        rng.bit_generator.state = ckpt["numpy_rng"]
        torch.set_rng_state(ckpt["torch_rng"])
        budget_s = state["budget_s"]
    elif init_from is not None:
        source = Path(init_from) / part.name / checkpoint.CKPT_NAME
        if not source.exists():
            raise FileNotFoundError(f"{source}: no checkpoint of {part.name} to start from")
        start = checkpoint.load(source)
        if _architecture(start["settings"]["config"]) != _architecture(settings["config"]):
            raise RuntimeError(f"{source} has another architecture: {start['settings']['config']}")
        model.load_state_dict(start["ema"])
        ema.load_state_dict(start["ema"])

    world.barrier()  # every rank has read the checkpoint before rank 0 writes one
    net = _loss_net(part, world)

    def save() -> None:
        if not world.is_main:
            return
        checkpoint.save_atomic({"settings": settings, "model": model.state_dict(),
                                "ema": ema.state_dict(), "optimizer": opt.state_dict(),
                                "numpy_rng": rng.bit_generator.state,
                                "torch_rng": torch.get_rng_state(), "state": state}, path)

    def log(entry: dict) -> None:
        if not world.is_main:
            return
        with open(part_dir / "log.jsonl", "a") as f:
            f.write(json.dumps(entry) + "\n")

    def finished() -> bool:
        return _is_finished(state)

    session_start, session_step = time.monotonic(), state["step"]
    elapsed_before = state["elapsed_s"]
    last_ckpt = last_val = time.monotonic()
    bar = tqdm(total=state["planned"], initial=state["step"], desc=part.name,
               dynamic_ncols=True, mininterval=1.0,
               disable=not (show_progress and world.is_main))
    model.train()
    while not finished() and (stop_at is None or state["step"] < stop_at):
        time_fraction = 0.0 if budget_s is None else state["elapsed_s"] / budget_s
        for group in opt.param_groups:
            group["lr"] = hyper.lr * lr_factor(state["step"], state["planned"], hyper,
                                               time_fraction)
        draws = rank_rng(seed, part.name, world.rank, state["step"]) if world.distributed \
            else rng
        loss = net(part.batch(draws))
        opt.zero_grad(set_to_none=True)
        loss.backward()  # under DDP: the gradients averaged over the ranks
        torch.nn.utils.clip_grad_norm_(model.parameters(), hyper.grad_clip)
        opt.step()
        _ema_update(ema, model, state["step"], hyper.ema_decay)
        state["step"] += 1
        now = time.monotonic()
        value, (elapsed,) = world.step_sync(float(loss.detach()),
                                            [elapsed_before + now - session_start])
        state["elapsed_s"] = elapsed
        running = state["loss"]
        state["loss"] = value if running is None else 0.98 * running + 0.02 * value
        bar.update(1)
        if state["step"] % 25 == 0:
            bar.set_postfix_str(f"loss {state['loss']:.4f}", refresh=False)
        if budget_s is not None and state["step"] % ESTIMATE_EVERY_STEPS == 0:
            # the bar's total: steps this budget allows at the throughput so far
            rate = (state["step"] - session_step) / max(now - session_start, 1e-9)
            estimate = state["step"] + int((budget_s - state["elapsed_s"]) * rate)
            bar.total = estimate if state["planned"] is None else min(estimate,
                                                                      state["planned"])
        if world.is_main and now - last_val >= hyper.val_every_s and not finished():
            metrics = part.validate(ema)
            if metrics:
                entry = {"step": state["step"], "elapsed_s": state["elapsed_s"],
                         "loss": state["loss"], **metrics}
                state["history"].append(entry)
                log(entry)
                bar.write(f"[{part.name}] step {state['step']}: {part.progress(metrics)}")
            last_val = time.monotonic()
        if world.is_main and now - last_ckpt >= CKPT_EVERY_S:
            save()
            last_ckpt = now
    bar.close()
    if finished() and state["planned"] is None:  # a time-budget run: as many as it took
        state["planned"] = state["step"]
    stopped_early = stop_at is not None and not finished()
    save()
    if stopped_early:
        world.barrier()
        return {"step": state["step"], "stopped_at": stop_at}
    if world.is_main:
        result = _finish(part, ema, state, seed, world, time.monotonic() - session_start,
                         part_dir / "metrics.json")
    world.barrier()  # the others wait for rank 0's final validation and metrics
    return result if world.is_main else json.loads((part_dir / "metrics.json").read_text())


def _finish(part: Part, ema: torch.nn.Module, state: dict, seed: int, world: World,
            session_s: float, metrics_path: Path) -> dict:
    """Final validation (EMA weights) and OUT/<part>/metrics.json; the metrics."""
    final = part.validate(ema)
    hyper = part.hyper
    result = {
        "part": part.name, "steps": state["step"], "planned_steps": state["planned"],
        "train_time_s": round(state["elapsed_s"], 1),
        "steps_per_s": round(state["step"] / max(state["elapsed_s"], 1e-9), 2),
        "batch": hyper.batch, "world_size": world.size,
        "global_batch": world.size * hyper.batch,
        "samples_seen": state["step"] * world.size * hyper.batch,
        "params": n_params(part.model), "final_loss": state["loss"],
        "validation": final, "config": part.config(), "hyper": asdict(hyper),
        "seed": seed, "history": state["history"],
        "last_session_s": round(session_s, 1),
    }
    write_json_atomic(metrics_path, result, sort_keys=False)
    if final:
        print(f"[{part.name}] final: {part.progress(final)}")
    return result

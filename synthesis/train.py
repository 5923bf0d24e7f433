"""Training loop: joint training of the dual metric, the controller and `alpha`, `mu`.

Float32 throughout (`TRAIN_DTYPE`). Randomness comes from one `seed` split into independent
streams (`stream_seed`): network initialisation, training set, validation set (so the two sets
never share points), the per-epoch shuffle and the random `L_PD` directions per step. The
training set is drawn once and reshuffled every epoch; the last partial batch is dropped. Adam,
StepLR (x `lr_gamma` every `lr_step_epochs` epochs). After every epoch the validation set is
evaluated with exact eigenvalues (loss terms and the fraction of points meeting each condition),
and `metrics.jsonl`, `last.pt`, `NAME.pt` (best on validation) and `state.pt` are written (see
`synthesis.run_files`). Ctrl-C stops after the current step and saves a resumable state
(`synthesis.run_control` defers it and checks a resumed run's config).
Hard examples (`synthesis.hard_examples`): `data.vertex_fraction` of the training rows get
`(u*, w)` at box vertices; with `mine.pool > 0`, after every epoch but the last the mined points
overwrite random training rows (the training set is then kept in `state.pt` for resuming);
with `mine.state_keep > 0`, so do the points of the worst-case state search
(`synthesis.state_mining`), on other random rows.
With `loss.c1_box_weight > 0`, every step also penalises C1 at `data.c1_box_batch` fresh states
of the domain's gridding box (`rccm_verify.systems.quadrotor.state_box`; seeded by epoch and step, so resuming
redraws the same ones), and validation reports the fraction of `n_val // 8` fixed box states
where C1 < 0 (`C1_box`, outside the per-point `all`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
from torch import Tensor
from tqdm import tqdm

from rccm_verify.systems.quadrotor.domain import Samples
from rccm_verify.conditions.lmi import RCCMBlocks, assemble, c1_block
from rccm_verify.systems.quadrotor.state_box import box_from_domain, sample_box_states
from rccm_verify.systems.base import make_system
from synthesis.config import TrainConfig
from synthesis.hard_examples import mine_hard, snap_to_vertices
from synthesis.losses import LossTerms, ccm_loss, rccm_loss
from synthesis.model import RCCMModel, build_model
from synthesis.run_control import deferred_sigint, prepare_run
from synthesis.run_files import RunPaths, save_model, save_state, write_config, write_metrics
from synthesis.state_mining import mine_states, other_rows
from synthesis.validation import condition_holds

__all__ = ["TRAIN_DTYPE", "TrainResult", "stream_seed", "make_datasets", "batch_loss",
           "validate", "train"]

TRAIN_DTYPE = torch.float32
_INIT, _TRAIN, _VAL, _SHUFFLE, _DIRS, _VERTEX, _MINE, _BOX, _BOX_VAL, _STATES = range(10)  # seeds


def stream_seed(seed: int, *keys: int) -> int:
    """An independent 63-bit seed for the stream `keys` of `seed` (numpy SeedSequence)."""
    state = np.random.SeedSequence([seed, *keys]).generate_state(2, dtype=np.uint32)
    return (int(state[0]) << 31) ^ int(state[1])


def _generator(seed: int, *keys: int, device: str = "cpu") -> torch.Generator:
    return torch.Generator(device=device).manual_seed(stream_seed(seed, *keys))


def make_datasets(cfg: TrainConfig, device: str = "cpu") -> tuple[Samples, Samples]:
    """Training and validation samples from `cfg.domain`, on independent seed streams; the
    training set's `data.vertex_fraction` rows are snapped to `(u*, w)` box vertices."""
    train_set = cfg.domain.sample(cfg.data.n_train, _generator(cfg.seed, _TRAIN), TRAIN_DTYPE, device)
    if cfg.data.vertex_fraction > 0:
        train_set = snap_to_vertices(train_set, cfg.domain, cfg.data.vertex_fraction,
                                     _generator(cfg.seed, _VERTEX))
    val_set = cfg.domain.sample(cfg.data.n_val, _generator(cfg.seed, _VAL), TRAIN_DTYPE, device)
    return train_set, val_set


def _box_batch(cfg: TrainConfig, n: int, *keys: int, device: str = "cpu") -> Tensor | None:
    """`n` training-dtype states of the domain's gridding box from seed stream `keys`, or None
    when `loss.c1_box_weight` is 0."""
    if cfg.loss.c1_box_weight == 0:
        return None
    return sample_box_states(box_from_domain(cfg.domain), n, _generator(cfg.seed, *keys),
                             TRAIN_DTYPE, device)


def batch_loss(model: RCCMModel, system, batch: Samples, cfg: TrainConfig, *,
               estimator: str | None = None, generator: torch.Generator | None = None,
               box_x: Tensor | None = None) -> tuple[LossTerms, RCCMBlocks]:
    """Assemble the blocks at `batch` and evaluate the (R)CCM loss (`cfg.loss`, or `estimator`);
    `box_x (B', n)`: states where C1 is also penalised (`loss.c1_box_weight`)."""
    r = cfg.rccm
    # full_jacobian=False: derivatives along tangent directions only; every condition block
    # is unchanged (only `A` is restricted to tangent vectors, and no loss uses `A`).
    blocks = assemble(system, model.metric, model.controller, batch.x, batch.x_star,
                      batch.u_star, batch.w, r.lam, model.alpha, model.mu, robust=r.robust,
                      full_jacobian=False)
    kw = {"m_low": r.m_low, "margin": cfg.loss.margin, "estimator": estimator or cfg.loss.estimator,
          "num_dirs": cfg.loss.num_dirs, "generator": generator,
          "c1_box": None if box_x is None else c1_block(system, model.metric, box_x, r.lam),
          "c1_box_weight": cfg.loss.c1_box_weight, "c1_weight": cfg.loss.c1_weight}
    if r.robust:
        return rccm_loss(blocks, model.alpha, alpha_low=r.alpha_low, alpha_weight=r.alpha_weight,
                         ccm_weight=cfg.loss.ccm_weight,
                         equality_weight=cfg.loss.equality_weight, **kw), blocks
    return ccm_loss(blocks, equality_weight=cfg.loss.equality_weight, **kw), blocks


def validate(model: RCCMModel, system, val_set: Samples, cfg: TrainConfig) -> dict[str, Any]:
    """Exact-eigenvalue loss terms (means) and fractions of points meeting each condition."""
    n, sums, counts = val_set.x.shape[0], {}, {}
    n_box = max(n // 8, 1)
    box = _box_batch(cfg, n_box, _BOX_VAL, device=val_set.x.device)
    with torch.no_grad():
        for start in range(0, n, cfg.data.val_batch_size):
            chunk = Samples(*(t[start:start + cfg.data.val_batch_size] for t in val_set))
            # box states split over the chunks in proportion, so the mean is over all of them
            lo, hi = start * n_box // n, min(start + cfg.data.val_batch_size, n) * n_box // n
            box_x = None if box is None or hi <= lo else box[lo:hi]
            terms, blocks = batch_loss(model, system, chunk, cfg, estimator="exact", box_x=box_x)
            size = chunk.x.shape[0]
            for k, v in terms.as_floats().items():
                sums[k] = sums.get(k, 0.0) + v * size
            holds = condition_holds(blocks, m_low=cfg.rccm.m_low, m_up=cfg.rccm.m_up,
                                    robust=cfg.rccm.robust)
            for k, v in holds.items():
                counts[k] = counts.get(k, 0) + int(v.sum())
        fraction = {k: c / n for k, c in counts.items()}
        if box is not None:
            c1 = c1_block(system, model.metric, box, cfg.rccm.lam)
            fraction["C1_box"] = float((torch.linalg.eigvalsh(c1)[:, -1] < 0).double().mean())
    return {"loss": {k: v / n for k, v in sums.items()}, "fraction": fraction}


@dataclass(frozen=True)
class TrainResult:
    """Outcome of `train`: run folder paths, the selected epoch (1-based) and the history."""

    paths: RunPaths
    best_epoch: int | None
    history: list[dict[str, Any]]
    elapsed_s: float


def _score(cfg: TrainConfig, val: dict[str, Any], epoch: int) -> list[float]:
    """Lower is better, compared lexicographically ("last": every epoch beats the earlier ones)."""
    if cfg.runtime.select_on == "last":
        return [-float(epoch)]
    if cfg.runtime.select_on == "val_all":
        return [-val["fraction"]["all"], val["loss"]["total"]]
    return [val["loss"]["total"]]


def train(cfg: TrainConfig, out_dir: str | Path, *, resume: bool = False, progress: bool = True,
          on_step: Callable[[int, int], None] | None = None) -> TrainResult:
    """Train per `cfg` into `out_dir` (or continue the run there with `resume`).

    `on_step(epoch, step)` is called after each optimiser step (0-based epoch, steps done).
    Ctrl-C (or a `KeyboardInterrupt` from `on_step`) saves `state.pt` and `last.pt`, then
    re-raises; `train(..., resume=True)` continues bit-for-bit where it stopped.
    """
    paths = RunPaths(Path(out_dir))
    state = prepare_run(cfg, paths, resume)
    torch.set_num_threads(cfg.runtime.threads)
    device = cfg.runtime.device
    system = make_system(cfg.system.name, cfg.system.params)
    model = build_model(cfg, system, stream_seed(cfg.seed, _INIT), TRAIN_DTYPE).to(device)
    optimizer = torch.optim.Adam(model.parameters(), lr=cfg.optim.lr)
    scheduler = torch.optim.lr_scheduler.StepLR(optimizer, cfg.optim.lr_step_epochs, cfg.optim.lr_gamma)
    run = {"epoch": 0, "step": 0, "sums": {}, "best": None, "best_epoch": None, "history": [],
           "elapsed_s": 0.0}
    if state is not None:
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        run.update({k: state[k] for k in run})
    paths.root.mkdir(parents=True, exist_ok=True)
    write_config(paths.config, cfg)
    train_set, val_set = make_datasets(cfg, device)
    if state is not None and state.get("train_set") is not None:  # mined rows included
        train_set = Samples(*(state["train_set"][k].to(device) for k in Samples._fields))
    started = time.perf_counter() - run["elapsed_s"]

    def snapshot() -> None:
        run["elapsed_s"] = time.perf_counter() - started
        kept = train_set._asdict() if cfg.mine.pool > 0 or cfg.mine.state_keep > 0 else None
        save_state(paths.state, cfg=cfg, model=model, optimizer=optimizer, scheduler=scheduler,
                   train_set=kept, **run)

    try:
        with deferred_sigint() as interrupted:
            while run["epoch"] < cfg.optim.epochs:
                _train_epoch(cfg, model, system, optimizer, train_set, run, progress, on_step,
                             interrupted)
                _finish_epoch(cfg, model, system, scheduler, val_set, run, paths, started, progress,
                              train_set)
                snapshot()
                if interrupted():  # Ctrl-C during validation: stop at the epoch boundary
                    raise KeyboardInterrupt
    except KeyboardInterrupt:
        snapshot()
        save_model(paths.last, model, system, cfg, run["history"], {"interrupted": True,
                   "epoch": run["epoch"], "step": run["step"]})
        raise
    return TrainResult(paths, run["best_epoch"], run["history"], time.perf_counter() - started)


def _train_epoch(cfg: TrainConfig, model: RCCMModel, system, optimizer, train_set: Samples,
                 run: dict[str, Any], progress: bool, on_step, interrupted) -> None:
    epoch, bs = run["epoch"], cfg.data.batch_size
    n_batches = cfg.data.n_train // bs
    perm = torch.randperm(cfg.data.n_train, generator=_generator(cfg.seed, _SHUFFLE, epoch))
    bar = tqdm(total=n_batches, initial=run["step"], disable=not progress, leave=False,
               desc=f"epoch {epoch + 1}/{cfg.optim.epochs}", unit="step")
    with bar:
        while run["step"] < n_batches:
            idx = perm[run["step"] * bs:(run["step"] + 1) * bs].to(train_set.x.device)
            gen = None
            if cfg.loss.estimator == "random":
                gen = _generator(cfg.seed, _DIRS, epoch, run["step"], device=cfg.runtime.device)
            box_x = _box_batch(cfg, cfg.data.c1_box_batch, _BOX, epoch, run["step"],
                               device=train_set.x.device)
            terms, _ = batch_loss(model, system, Samples(*(t[idx] for t in train_set)), cfg,
                                  generator=gen, box_x=box_x)
            if not torch.isfinite(terms.total):
                raise RuntimeError(f"non-finite training loss at epoch {epoch + 1}, step {run['step']}")
            optimizer.zero_grad(set_to_none=True)
            terms.total.backward()
            if cfg.optim.grad_clip is not None:
                torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.optim.grad_clip)
            optimizer.step()
            for k, v in terms.as_floats().items():
                run["sums"][k] = run["sums"].get(k, 0.0) + v
            run["step"] += 1
            bar.update()
            bar.set_postfix(loss=f"{run['sums']['total'] / run['step']:.4g}")
            if on_step is not None:
                on_step(epoch, run["step"])
            if interrupted():
                raise KeyboardInterrupt


def _mine(cfg: TrainConfig, model: RCCMModel, system, epoch: int,
          n_train: int) -> tuple[Tensor, Samples, dict[str, float]] | None:
    """Mined points for the next epoch and the training rows they replace, or None."""
    if cfg.mine.pool == 0 or epoch + 1 >= cfg.optim.epochs:
        return None
    gen = _generator(cfg.seed, _MINE, epoch)
    mined, scores = mine_hard(model, system, cfg.domain, pool=cfg.mine.pool, keep=cfg.mine.keep,
                              lam=cfg.rccm.lam, robust=cfg.rccm.robust, generator=gen,
                              dtype=TRAIN_DTYPE, vertex_fraction=cfg.data.vertex_fraction,
                              steps=cfg.mine.steps, step_size=cfg.mine.step_size,
                              chunk=cfg.data.val_batch_size, device=cfg.runtime.device)
    rows = torch.randperm(n_train, generator=gen)[:cfg.mine.keep]
    stats = {"max": float(scores.max()), "mean": float(scores.mean()),
             "violated": float((scores > 0).double().mean())}
    return rows, mined, stats


def _mine_worst_states(cfg: TrainConfig, model: RCCMModel, system, epoch: int,
                       train_set: Samples, taken: Tensor | None
                       ) -> tuple[Tensor, Samples, dict[str, float]] | None:
    """Points of the worst-case state search and the training rows (none of `taken`) they
    replace, or None (`mine.state_keep = 0`, or the last epoch)."""
    m = cfg.mine
    if m.state_keep == 0 or epoch + 1 >= cfg.optim.epochs:
        return None
    gen = _generator(cfg.seed, _STATES, epoch)
    started = time.perf_counter()
    found, scores, start = mine_states(
        model, system, cfg.domain, train_set, worst=m.state_worst,
        corners=(m.state_starts + 1) // 2, random=m.state_starts // 2, keep=m.state_keep,
        steps=m.state_steps, step_size=m.state_step_size, lam=cfg.rccm.lam,
        robust=cfg.rccm.robust, generator=gen, dtype=TRAIN_DTYPE, condition=m.state_condition,
        device=cfg.runtime.device)
    rows = other_rows(train_set.x.shape[0], taken, m.state_keep, gen)
    stats = {"max": float(scores.max()), "mean": float(scores.mean()),
             "violated": float((scores > 0).double().mean()), "start_max": float(start.max()),
             "seconds": time.perf_counter() - started}
    return rows, found, stats


def _finish_epoch(cfg: TrainConfig, model: RCCMModel, system, scheduler, val_set: Samples,
                  run: dict[str, Any], paths: RunPaths, started: float, progress: bool,
                  train_set: Samples) -> None:
    """Validate, mine, write the epoch's files, then advance `run` and overwrite the mined rows
    of `train_set` (mutated last, in one go, so an interruption anywhere before leaves a state
    that simply redoes this function)."""
    steps = max(run["step"], 1)
    val = validate(model, system, val_set, cfg)
    mined = _mine(cfg, model, system, run["epoch"], train_set.x.shape[0])
    states = _mine_worst_states(cfg, model, system, run["epoch"], train_set,
                                None if mined is None else mined[0])
    record = {"epoch": run["epoch"] + 1, "lr": scheduler.get_last_lr()[0],
              "train": {k: v / steps for k, v in run["sums"].items()},
              "val": val["loss"], "val_fraction": val["fraction"],
              "alpha": float(model.alpha.detach()), "mu": float(model.mu.detach()),
              "elapsed_s": time.perf_counter() - started}
    if mined is not None:
        record["mine"] = mined[2]
    if states is not None:
        record["mine_states"] = states[2]
    history = [*run["history"], record]
    provenance = {"epoch": record["epoch"], "selected_on": cfg.runtime.select_on}
    save_model(paths.last, model, system, cfg, history, provenance)
    score, best, best_epoch = _score(cfg, val, record["epoch"]), run["best"], run["best_epoch"]
    if best is None or score < best:
        best, best_epoch = score, record["epoch"]
        save_model(paths.best, model, system, cfg, history, {**provenance, "score": score})
    write_metrics(paths.metrics, history)
    scheduler.step()
    if mined is not None:
        rows = mined[0].to(train_set.x.device)
        for target, source in zip(train_set, mined[1]):
            target[rows] = source
    if states is not None:
        rows = states[0].to(train_set.x.device)
        for target, source in zip(train_set, states[1]):
            target[rows] = source.to(target)
    run.update(epoch=run["epoch"] + 1, step=0, sums={}, history=history, best=best,
               best_epoch=best_epoch)
    if progress:
        tqdm.write(_summary(record))


def _summary(rec: dict[str, Any]) -> str:
    tr = " ".join(f"{k}={v:.3g}" for k, v in rec["train"].items())
    fr = " ".join(f"{k}={v:.3f}" for k, v in rec["val_fraction"].items())
    return (f"epoch {rec['epoch']} lr={rec['lr']:.1e} alpha={rec['alpha']:.3f} mu={rec['mu']:.3f} "
            f"| train {tr} | val total={rec['val']['total']:.4g} | holds {fr}")

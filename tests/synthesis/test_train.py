"""Training loop, run files, resume and the command line, on tiny configs (seconds each)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from rccm_verify.io.checkpoint import load_checkpoint
from rccm_verify.systems.base import make_system
from synthesis.cli import main
from synthesis.config import TrainConfig
from synthesis.model import build_model
from synthesis.train import make_datasets, stream_seed, train, validate
from tests.synthesis.tiny import interrupted_then_resumed, tiny_config

CONFIGS = Path(__file__).resolve().parents[2] / "synthesis" / "configs"


_tiny = tiny_config


def _weights(path: Path) -> dict[str, torch.Tensor]:
    state = torch.load(path / "state.pt", weights_only=True)
    return state["model"]


def _without_times(history: list[dict]) -> list[dict]:
    return [{k: v for k, v in rec.items() if k != "elapsed_s"} for rec in history]


def test_stream_seeds_are_distinct_and_reproducible() -> None:
    seeds = {stream_seed(0, k) for k in range(5)} | {stream_seed(1, k) for k in range(5)}
    assert len(seeds) == 10 and stream_seed(3, 2, 7) == stream_seed(3, 2, 7)


def test_training_blocks_equal_the_full_jacobian_assembly() -> None:
    """batch_loss assembles with full_jacobian=False; the condition blocks must not change."""
    from rccm_verify.conditions.lmi import assemble
    from synthesis.train import batch_loss

    cfg, system = _tiny(), make_system("quadrotor", {})
    model = build_model(cfg, system, 0)
    batch = make_datasets(cfg)[1]
    _, lean = batch_loss(model, system, batch, cfg)
    full = assemble(system, model.metric, model.controller, *batch, cfg.rccm.lam, model.alpha,
                    model.mu, robust=True, full_jacobian=True)
    for name in ("W", "Ccm", "R1", "R2", "C1", "C2", "C3"):
        ref = getattr(full, name)
        # float32, different contraction order: ~1e3 roundings of 6e-8 relative to the scale
        torch.testing.assert_close(getattr(lean, name), ref, rtol=0,
                                   atol=1e-4 * float(ref.detach().abs().max()), msg=name)


def test_training_and_validation_sets_differ() -> None:
    train_set, val_set = make_datasets(_tiny())
    assert train_set.x.dtype == torch.float32
    assert torch.cdist(val_set.x_star[:, :6], train_set.x_star[:, :6]).min() > 0


@pytest.mark.slow
def test_training_reduces_loss_and_violations(tmp_path: Path) -> None:
    cfg = _tiny(epochs=6, data={"n_train": 512, "n_val": 256, "batch_size": 64,
                                "val_batch_size": 256},
                optim={"lr_step_epochs": 100})
    system = make_system("quadrotor", {})
    _, val_set = make_datasets(cfg)
    fresh = build_model(cfg, system, stream_seed(cfg.seed, 0))  # the run's initial weights
    before = validate(fresh, system, val_set, cfg)
    result = train(cfg, tmp_path / "run", progress=False)
    after = result.history[-1]
    assert after["val"]["total"] < 0.5 * before["loss"]["total"]
    conditions = ("R1", "R2", "C1", "W_upper", "W_lower")
    violated = lambda frac: sum(1.0 - frac[k] for k in conditions)  # noqa: E731
    assert violated(after["val_fraction"]) < violated(before["fraction"])
    assert after["val_fraction"]["C1"] > before["fraction"]["C1"]


@pytest.mark.parametrize("estimator", ["exact", "random"])
def test_fixed_seed_gives_identical_first_epoch(tmp_path: Path, estimator: str) -> None:
    cfg = _tiny(epochs=1, loss={"estimator": estimator, "num_dirs": 64})
    a = train(cfg, tmp_path / "a", progress=False).history
    b = train(cfg, tmp_path / "b", progress=False).history
    assert _without_times(a) == _without_times(b)
    other_seed = TrainConfig.from_dict({**cfg.to_dict(), "seed": 1})
    c = train(other_seed, tmp_path / "c", progress=False).history
    assert c[0]["train"]["total"] != a[0]["train"]["total"]


def test_resume_after_interrupt_reproduces_the_uninterrupted_run(tmp_path: Path) -> None:
    cfg = _tiny(epochs=2)
    straight = train(cfg, tmp_path / "straight", progress=False)

    def stop(epoch: int, step: int) -> None:
        if (epoch, step) == (0, 2):
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(cfg, tmp_path / "cut", progress=False, on_step=stop)
    state = torch.load(tmp_path / "cut" / "state.pt", weights_only=True)
    assert (state["epoch"], state["step"]) == (0, 2)
    assert load_checkpoint(tmp_path / "cut" / "last.pt").provenance["interrupted"] is True
    resumed = train(cfg, tmp_path / "cut", resume=True, progress=False)
    assert _without_times(resumed.history) == _without_times(straight.history)
    for key, value in _weights(tmp_path / "straight").items():
        assert torch.equal(value, _weights(tmp_path / "cut")[key]), key


def test_resume_can_extend_the_epochs(tmp_path: Path) -> None:
    train(_tiny(epochs=1), tmp_path / "run", progress=False)
    longer = train(_tiny(epochs=2), tmp_path / "run", resume=True, progress=False)
    assert [rec["epoch"] for rec in longer.history] == [1, 2]
    assert longer.history[1]["lr"] == pytest.approx(0.1 * longer.history[0]["lr"])  # StepLR


def test_run_files_and_best_on_validation(tmp_path: Path) -> None:
    result = train(_tiny(epochs=3), tmp_path / "run", progress=False)
    run = tmp_path / "run"
    lines = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert lines == result.history and len(lines) == 3
    assert TrainConfig.from_dict(json.loads((run / "config.json").read_text())) == _tiny(epochs=3)
    best = min(lines, key=lambda rec: rec["val"]["total"])["epoch"]
    assert result.best_epoch == best
    ckpt = load_checkpoint(run / "run.pt", dtype=torch.float32)
    assert ckpt.provenance["epoch"] == best and len(ckpt.metrics_history) == best
    assert ckpt.alpha == pytest.approx(lines[best - 1]["alpha"], rel=1e-6)
    last = load_checkpoint(run / "last.pt", dtype=torch.float32)
    assert last.metrics_history == lines and last.robust is True
    # the stored weights are the trained ones: W of last.pt equals W of the saved state
    model = build_model(_tiny(epochs=3), make_system("quadrotor", {}), 0)
    model.load_state_dict(_weights(run))
    x = make_datasets(_tiny())[1].x[:8]
    torch.testing.assert_close(last.metric(x), model.metric(x), rtol=0, atol=0)


def test_ccm_variant_trains_and_logs_its_terms(tmp_path: Path) -> None:
    result = train(_tiny(epochs=1, rccm={"robust": False}), tmp_path / "ccm", progress=False)
    rec = result.history[0]
    assert set(rec["train"]) == {"Ccm", "C1", "C2", "W_upper", "total"}
    assert "R1" not in rec["val_fraction"] and "Ccm" in rec["val_fraction"]
    assert load_checkpoint(tmp_path / "ccm" / "ccm.pt").robust is False


def test_existing_run_is_not_overwritten(tmp_path: Path) -> None:
    train(_tiny(epochs=1), tmp_path / "run", progress=False)
    from rccm_verify.errors import UserError

    with pytest.raises(UserError, match="already holds a run"):
        train(_tiny(epochs=1), tmp_path / "run", progress=False)


# ---- command line ------------------------------------------------------------------------

def _write_tiny_toml(path: Path, epochs: int = 1) -> Path:
    text = (CONFIGS / "quadrotor_rccm.toml").read_text()
    for old, new in (("hidden = [128, 128]", "hidden = [16]"), ("width = 45", "width = 4"),
                     ("n_train = 131072", "n_train = 128"), ("n_val = 32768", "n_val = 64"),
                     ("batch_size = 1024", "batch_size = 64"), ("epochs = 30", f"epochs = {epochs}")):
        assert old in text
        text = text.replace(old, new)
    path.write_text(text)
    return path


def test_cli_train_and_resume(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    toml = _write_tiny_toml(tmp_path / "tiny.toml")
    out = tmp_path / "runs" / "tiny"
    assert main(["train", "--config", str(toml), "--out", str(out), "--no-progress"]) == 0
    assert {p.name for p in out.iterdir()} >= {"tiny.pt", "last.pt", "metrics.jsonl", "config.json",
                                              "state.pt"}
    assert main(["train", "--out", str(out), "--resume", "--epochs", "2", "--no-progress"]) == 0
    assert len((out / "metrics.jsonl").read_text().splitlines()) == 2
    assert "done: best epoch" in capsys.readouterr().out


@pytest.mark.parametrize("args, message", [
    (["--config", "{tmp}/missing.toml"], "config file not found"),
    (["--config", "{tmp}/bad.toml"], "unknown key"),
    (["--resume"], "nothing to resume"),
    (["--config", "{tmp}/tiny.toml", "--resume"], "no resumable state"),
    (["--config", "{tmp}/tiny.toml", "--device", "cuda"], "cuda"),
    (["--config", "{tmp}/tiny.toml", "--epochs", "0"], "epochs"),
])
def test_cli_user_errors_exit_2_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture,
                                              args: list[str], message: str) -> None:
    if message == "cuda" and torch.cuda.is_available():
        pytest.skip("a CUDA device is present")
    _write_tiny_toml(tmp_path / "tiny.toml")
    (tmp_path / "bad.toml").write_text("[optim]\nlearning_rate = 1.0\n")
    argv = ["train", "--out", str(tmp_path / "out"), "--no-progress"]
    argv += [a.format(tmp=tmp_path) for a in args]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and message in err and "\n" not in err


@pytest.mark.slow
def test_ctrl_c_saves_a_resumable_state_and_exits_130(tmp_path: Path) -> None:
    """A real SIGINT to `python -m synthesis train`: exit 130, then `--resume` finishes."""
    import signal
    import subprocess
    import sys
    import time

    toml = _write_tiny_toml(tmp_path / "tiny.toml", epochs=200)
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "synthesis", "train", "--config", str(toml), "--out", str(out),
           "--no-progress"]
    # A background job inherits SIGINT = SIG_IGN, and Python then installs no KeyboardInterrupt
    # handler: give the child the default disposition, as an interactive shell would.
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 120
    while not (out / "state.pt").exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "--resume" in err
    done = torch.load(out / "state.pt", weights_only=True)["epoch"]
    assert 1 <= done < 200
    resume = cmd[:4] + ["--out", str(out), "--resume", "--epochs", str(done + 1), "--no-progress"]
    assert subprocess.run(resume, capture_output=True, timeout=120).returncode == 0
    assert len((out / "metrics.jsonl").read_text().splitlines()) == done + 1


def test_select_on_last_ships_the_final_epoch(tmp_path: Path) -> None:
    """`select_on = "last"`: the best model is the final epoch's (same weights as last.pt)."""
    cfg = tiny_config(epochs=3, runtime={"select_on": "last"})
    result = train(cfg, tmp_path / "run", progress=False)
    assert result.best_epoch == 3
    ckpt = load_checkpoint(tmp_path / "run" / "run.pt", dtype=torch.float64)
    last = load_checkpoint(tmp_path / "run" / "last.pt", dtype=torch.float64)
    assert ckpt.provenance["epoch"] == 3 and ckpt.provenance["selected_on"] == "last"
    x = make_datasets(cfg)[1].x[:8].double()
    torch.testing.assert_close(ckpt.metric(x), last.metric(x), rtol=0, atol=0)
    with pytest.raises(Exception, match="select_on"):
        tiny_config(runtime={"select_on": "newest"})


def test_c1_box_term_trains_c1_on_gridding_box_states(tmp_path: Path) -> None:
    """With `loss.c1_box_weight`, the step loss has a `C1_box` term (the hinge at box states,
    recomputed here from `c1_block` at the same seeded states), validation reports where C1 < 0
    on the box, and an interrupted run resumes to the same weights (states seeded per step)."""
    from rccm_verify.conditions.lmi import c1_block
    from rccm_verify.systems.quadrotor.state_box import box_from_domain, sample_box_states
    from synthesis.losses import lpd_exact
    from synthesis.train import _BOX, _generator, batch_loss

    cfg = _tiny(epochs=2, loss={"c1_box_weight": 2.0}, data={"c1_box_batch": 32})
    system = make_system(cfg.system.name, cfg.system.params)
    model = build_model(cfg, system, 0, torch.float32)
    box_x = sample_box_states(box_from_domain(cfg.domain), 32, _generator(cfg.seed, _BOX, 0, 0),
                              torch.float32)
    batch, _ = make_datasets(cfg)
    terms, _ = batch_loss(model, system, type(batch)(*(t[:64] for t in batch)), cfg, box_x=box_x)
    ref = 2.0 * lpd_exact(-c1_block(system, model.metric, box_x, cfg.rccm.lam), cfg.loss.margin)
    assert float(terms.terms["C1_box"].detach()) == pytest.approx(float(ref.detach().mean()),
                                                                  rel=1e-6)
    straight = train(cfg, tmp_path / "straight", progress=False)
    assert "C1_box" in straight.history[0]["train"] and "C1_box" in straight.history[0]["val"]
    assert 0.0 <= straight.history[-1]["val_fraction"]["C1_box"] <= 1.0
    resumed = interrupted_then_resumed(cfg, tmp_path / "cut", at=(1, 1))
    assert _without_times(resumed.history) == _without_times(straight.history)
    plain = train(_tiny(epochs=1), tmp_path / "plain", progress=False)
    assert "C1_box" not in plain.history[0]["train"]
    assert "C1_box" not in plain.history[0]["val_fraction"]

"""Starting and stopping a run (`synthesis.run_control`): the resumed-config comparison, the
refusals of `prepare_run`, and Ctrl-C deferred to a flag (a real SIGINT in this process)."""

from __future__ import annotations

import signal
import threading
from pathlib import Path

import pytest

from rccm_verify.errors import ConfigError, UserError
from synthesis.run_control import config_differences, deferred_sigint, prepare_run
from synthesis.run_files import RunPaths
from synthesis.train import train
from tests.synthesis.tiny import tiny_config


def test_config_differences_walks_tables_and_skips_the_resumable_keys() -> None:
    a = {"seed": 0, "optim": {"lr": 1e-2, "epochs": 2}, "runtime": {"device": "cpu"},
         "data": {"n_train": 192}}
    b = {"seed": 1, "optim": {"lr": 1e-3, "epochs": 5}, "runtime": {"device": "cuda"},
         "data": {"n_train": 192, "n_val": 64}}
    assert config_differences(a, b) == ["data.n_val", "optim.lr", "seed"]
    assert config_differences(a, a) == []
    assert config_differences({"optim": 1}, {"optim": {"lr": 1}}) == ["optim"]  # table vs value


def test_prepare_run_refuses_an_overwrite_and_a_changed_config(tmp_path: Path) -> None:
    paths = RunPaths(tmp_path / "run")
    assert prepare_run(tiny_config(epochs=1), paths, resume=False) is None  # empty folder
    train(tiny_config(epochs=1), paths.root, progress=False)
    with pytest.raises(UserError, match="already holds a run"):
        prepare_run(tiny_config(epochs=1), paths, resume=False)
    with pytest.raises(ConfigError, match="'optim.lr'"):
        prepare_run(tiny_config(epochs=1, optim={"lr": 5e-3}), paths, resume=True)
    state = prepare_run(tiny_config(epochs=3), paths, resume=True)  # more epochs: allowed
    assert state is not None and state["epoch"] == 1


def test_first_ctrl_c_sets_the_flag_and_a_second_interrupts() -> None:
    before = signal.getsignal(signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):
        with deferred_sigint() as interrupted:
            assert interrupted() is False
            signal.raise_signal(signal.SIGINT)
            assert interrupted() is True  # deferred: no KeyboardInterrupt yet
            signal.raise_signal(signal.SIGINT)
            pytest.fail("the second Ctrl-C did not interrupt")
    assert signal.getsignal(signal.SIGINT) is before  # handler restored


def test_deferred_sigint_is_a_no_op_off_the_main_thread() -> None:
    seen: list[bool] = []

    def run() -> None:
        with deferred_sigint() as interrupted:
            seen.append(interrupted())

    worker = threading.Thread(target=run)
    worker.start()
    worker.join()
    assert seen == [False]

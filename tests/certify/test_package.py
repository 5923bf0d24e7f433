"""The package's public names resolve, and importing it does not load cvxpy or CasADi."""

from __future__ import annotations

import subprocess
import sys

import certify


def test_every_public_name_resolves():
    for name in certify.__all__:
        assert getattr(certify, name) is not None, name


def test_plain_import_is_light():
    code = "import sys, certify; print('cvxpy' in sys.modules, 'casadi' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stdout.split() == ["False", "False"]

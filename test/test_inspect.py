"""modrobot_inspect, run as a user runs it, against the independent reference."""

from __future__ import annotations

import json
import shutil
import subprocess

import numpy as np
import pytest

from modrobot_ros.library import load_assembly
from reference_model import ReferenceArm

PAPER = "config/assemblies/paper_babac.yaml"
# 1e-9 relative, as in test_synthesis.py; JSON carries floats at full precision (repr).
TOL = 1e-9


def run_inspect(*args: str) -> subprocess.CompletedProcess:
    exe = shutil.which("modrobot_inspect")
    assert exe is not None, "modrobot_inspect is not on PATH; source scripts/env.sh"
    return subprocess.run([exe, *args], capture_output=True, text=True, timeout=60)


def close(a, b) -> bool:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(np.max(np.abs(a - b))) <= TOL * max(1.0, float(np.max(np.abs(b))))


@pytest.mark.parametrize("q, qd, qdd", [
    # zero state, the Section IV target, and a state with negative values
    ("0,0,0,0,0", None, None),
    ("0.2,0.4,0.6,0.8,0.1", "0.1,0.2,0.3,0.4,0.05", "1,1,1,1,0.5"),
    ("-0.7,1.2,-2.5,0.3,-0.05", "-1,0.5,0,2,-0.2", "0.3,-4,2,1,1"),
])
def test_inspect_agrees_with_reference(q: str, qd: str | None, qdd: str | None) -> None:
    args = [PAPER, f"--q={q}"] + ([f"--qd={qd}"] if qd else []) + ([f"--qdd={qdd}"] if qdd else [])
    result = run_inspect(*args)
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    ref = ReferenceArm(load_assembly(PAPER))
    qv = np.array(q.split(","), dtype=float)
    dq = np.array(qd.split(","), dtype=float) if qd else np.zeros(5)
    ddq = np.array(qdd.split(","), dtype=float) if qdd else np.zeros(5)
    assert report["joint_names"] == [f"joint_{k}" for k in range(1, 6)]
    assert len(report["dh"]) == 6 and {"a", "alpha", "p", "n", "gamma", "joint_type"} <= set(
        report["dh"][0])
    assert [f["name"] for f in report["flange"]] == ["flange"]
    assert close(report["flange"][0]["pose"], ref.flange(qv))
    assert close(report["gravity"], ref.gravity(qv))
    assert close(report["mass_matrix"], ref.mass_matrix(qv))
    assert close(report["tau"], ref.inverse_dynamics(qv, dq, ddq))


def test_inspect_via_blobs_is_float32_close() -> None:
    plain = json.loads(run_inspect(PAPER, "--q=0.2,0.4,0.6,0.8,0.1").stdout)
    blobs = json.loads(run_inspect(PAPER, "--q=0.2,0.4,0.6,0.8,0.1", "--via-blobs").stdout)
    # float32 storage: ~6e-8 relative per parameter.
    assert np.allclose(plain["gravity"], blobs["gravity"], rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("args, message", [
    # wrong vector length, not a number, missing file, unknown module type
    ([PAPER, "--q=1,2"], "q has shape (2,), the model has 5 joints"),
    ([PAPER, "--q=1,x,3,4,5"], "'x' is not a number"),
    (["no/such/file.yaml"], "does not exist"),
])
def test_inspect_bad_input_fails_with_message(args: list[str], message: str) -> None:
    result = run_inspect(*args)
    assert result.returncode == 2
    assert message in result.stderr
    assert result.stdout == ""

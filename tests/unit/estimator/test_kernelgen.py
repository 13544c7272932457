"""The default model's generated F P F^T kernel: ekf.py holds exactly what kernelgen.py writes,
and that code equals the matrix product."""

from __future__ import annotations

import random

import numpy as np

from services.estimator import kernelgen


def test_ekf_py_holds_the_generated_kernel_unedited():
    text = kernelgen.EKF.read_text()
    assert kernelgen.current_block(text) == kernelgen.block(), (
        "ekf.py's generated block differs from kernelgen.py's output: change F_ROWS and run "
        "python -m services.estimator.kernelgen --write, never the block by hand")


def test_the_generated_lines_equal_the_matrix_product():
    rng = random.Random(3)
    sym = {name: rng.uniform(-1, 1) for row in kernelgen.F_ROWS.values() for name in row.values()
           if name not in ("1", "-gd")}
    sym["gd"] = 0.004
    F = np.eye(8)
    for i, row in kernelgen.F_ROWS.items():
        F[i] = 0.0
        for k, name in row.items():
            F[i, k] = 1.0 if name == "1" else -sym["gd"] if name == "-gd" else sym[name]
    M = np.array([[rng.uniform(-1, 1) for _ in range(8)] for _ in range(8)])
    P = M @ M.T
    env = dict(sym) | {f"A{i}{j}": P[i, j] for i in range(8) for j in range(i, 8)}
    exec("\n".join(kernelgen.kernel_lines()), {}, env)  # our own generated code, run as ekf.py runs it
    want = F @ P @ F.T
    for i in range(8):
        for j in range(i, 8):
            assert abs(env[f"A{i}{j}"] - want[i, j]) < 1e-12
